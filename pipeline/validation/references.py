"""Where a USD file's references point, checked before anything is composed or opened.

``ganhead validate`` must not read files outside the asset it was given: a sublayer, reference,
payload or texture may only name a regular file inside the asset's folder (the folder of the file
being validated) or one of the configured search paths. Absolute paths and ``..`` that leave those
folders, symbolic links that point out of them, FIFOs, devices and folders are refused without
being opened, and without saying whether the target exists (so the validator is no file-existence
oracle). Layers are read one by one with ``Sdf.Layer.FindOrOpen`` (no composition).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

MAX_LAYERS = 500  # distinct layers followed from one asset
MAX_REFERENCES = 20000  # asset paths looked at from one asset
MAX_COMPOSED_PRIMS = 1_000_000  # prims the references of one asset may expand to


@dataclass(frozen=True)
class RefProblem:
    """One refused reference.

    Attributes:
        layer: the layer that authors it (its identifier).
        where: the spec path (or ``sublayers``) that holds it.
        asset_path: the path as authored.
        kind: ``composition`` (sublayer, reference, payload) or ``asset`` (an asset-valued attribute).
        error: the issue's error name (``OutsideAssetFolder``, ``NotRegularFile``, ``TooManyReferences``).
        message: one line.
    """

    layer: str
    where: str
    asset_path: str
    kind: str
    error: str
    message: str


def _inside(path: str, roots: Sequence[str]) -> bool:
    return any(path == r or path.startswith(r.rstrip(os.sep) + os.sep) for r in roots)


def check_target(authored: str, anchor_dir: str, roots: Sequence[str]) -> tuple[str, str] | None:
    """``(error, why)`` when ``authored`` (anchored at ``anchor_dir``) may not be read, else None.

    ``roots`` are real (symlink-free) absolute folders that references may point into.
    """
    if "://" in authored or authored.startswith("@"):
        return ("OutsideAssetFolder", "is a URI; only files inside the asset's folder may be referenced")
    if os.path.isabs(authored):
        if not _inside(os.path.normpath(authored), roots):
            return ("OutsideAssetFolder", "is an absolute path outside the asset's folder and the search paths")
        target = os.path.normpath(authored)
    else:
        target = os.path.normpath(os.path.join(anchor_dir, authored))
        if not _inside(target, roots):
            return ("OutsideAssetFolder", "leaves the asset's folder ('..')")
    real = os.path.realpath(target)
    if not _inside(real, roots):
        return ("OutsideAssetFolder", "is a symbolic link to a file outside the asset's folder")
    try:
        mode = os.stat(real).st_mode
    except OSError:
        return None  # missing: the rules that need the file say so
    if not stat.S_ISREG(mode):
        return ("NotRegularFile", "is not a regular file (a FIFO, device or folder is never opened)")
    return None


def _asset_values(value: object) -> Iterable[str]:
    from pxr import Sdf

    if isinstance(value, Sdf.AssetPath):
        yield value.path
    elif isinstance(value, (list, tuple)) or type(value).__name__ == "AssetPathArray":
        for item in value:  # type: ignore[union-attr]
            if isinstance(item, Sdf.AssetPath):
                yield item.path


def _layer_assets(layer: object) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """``(composition, assets)``: ``(where, authored path)`` of the layer's arcs and asset-valued fields."""
    from pxr import Sdf

    composition = [("sublayers", p) for p in layer.subLayerPaths]  # type: ignore[attr-defined]
    assets: list[tuple[str, str]] = []

    def visit(path: Sdf.Path) -> None:
        spec = layer.GetObjectAtPath(path)  # type: ignore[attr-defined]
        if isinstance(spec, Sdf.PrimSpec):
            for op_name in ("referenceList", "payloadList"):
                op = getattr(spec, op_name, None)
                if op is None:
                    continue
                for item in op.GetAddedOrExplicitItems():
                    if item.assetPath:
                        composition.append((str(path), item.assetPath))
        elif isinstance(spec, Sdf.AttributeSpec):
            if spec.HasDefaultValue():
                assets.extend((str(path), a) for a in _asset_values(spec.default) if a)
            for t in layer.ListTimeSamplesForPath(path):  # type: ignore[attr-defined]
                sample = layer.QueryTimeSample(path, t)  # type: ignore[attr-defined]
                assets.extend((str(path), a) for a in _asset_values(sample) if a)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)  # type: ignore[attr-defined]
    return composition, assets


def scan_references(path: Path, search_paths: Sequence[Path] = ()) -> list[RefProblem]:
    """Every refused reference reachable from ``path``'s layers (``.usdz``: none leave the package).

    Layers inside the allowed folders are followed (each once, at most `MAX_LAYERS`); nothing
    outside them is opened.
    """
    from pxr import Sdf

    roots = [os.path.realpath(path.parent)] + [os.path.realpath(p) for p in search_paths]
    if path.suffix.lower() == ".usdz":
        return _scan_package(path)
    problems: list[RefProblem] = []
    todo = [os.path.realpath(path)]
    seen: set[str] = set()
    looked = 0
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        if len(seen) > MAX_LAYERS:
            why = f"more than {MAX_LAYERS} layers are referenced; not followed further"
            problems.append(RefProblem(current, "", "", "composition", "TooManyReferences", why))
            break
        try:
            layer = Sdf.Layer.FindOrOpen(current)
        except Exception:  # noqa: BLE001 - a layer that does not parse: the stage rules say why
            layer = None
        if layer is None:
            continue
        composition, assets = _layer_assets(layer)
        anchor = os.path.dirname(current)
        for kind, items in (("composition", composition), ("asset", assets)):
            for where, authored in items:
                looked += 1
                if looked > MAX_REFERENCES:
                    why = f"more than {MAX_REFERENCES} asset paths; not checked further"
                    problems.append(RefProblem(current, where, authored, kind, "TooManyReferences", why))
                    return problems
                bad = check_target(authored, anchor, roots)
                if bad is not None:
                    error, why = bad
                    problems.append(RefProblem(layer.identifier, where, authored, kind, error, f"{authored!r} {why}"))
                elif kind == "composition" and "://" not in authored:
                    target = authored if os.path.isabs(authored) else os.path.join(anchor, authored)
                    real = os.path.realpath(target)
                    if os.path.isfile(real):
                        todo.append(real)
    return problems


def _scan_package(path: Path) -> list[RefProblem]:
    """A ``.usdz``: every path its layers author must stay inside the package (relative, no ``..``)."""
    from pxr import Sdf

    problems: list[RefProblem] = []
    todo = [str(path)]
    seen: set[str] = set()
    while todo and len(seen) < MAX_LAYERS:
        identifier = todo.pop()
        if identifier in seen:
            continue
        seen.add(identifier)
        try:
            layer = Sdf.Layer.FindOrOpen(identifier)
        except Exception:  # noqa: BLE001 - a layer that does not parse: the stage rules say why
            layer = None
        if layer is None:
            continue
        composition, assets = _layer_assets(layer)
        for kind, items in (("composition", composition), ("asset", assets)):
            for where, authored in items:
                if "://" in authored or os.path.isabs(authored) or ".." in Path(authored).parts:
                    why = f"{authored!r} points outside the package; a usdz may only reference its own members"
                    problems.append(RefProblem(layer.identifier, where, authored, kind, "OutsideAssetFolder", why))
                elif kind == "composition":
                    todo.append(layer.ComputeAbsolutePath(authored))
    return problems


def composed_prims(path: Path, limit: int = MAX_COMPOSED_PRIMS) -> int:
    """An upper estimate of the prims ``path`` composes to, counted on the layers without composing.

    Every prim spec counts once, plus, for each reference or payload, the prims of the subtree it
    brings in (internal ``</Prim>`` references and other layers' default or named prims), every
    variant included. Counting stops as soon as ``limit`` is passed (a few kilobytes of nested
    references can otherwise expand to millions of prims and keep the composer busy for minutes).
    """
    from pxr import Sdf

    layers: dict[str, Sdf.Layer | None] = {}
    memo: dict[tuple[str, str], int] = {}
    busy: set[tuple[str, str]] = set()

    def layer_of(identifier: str) -> Sdf.Layer | None:
        if identifier not in layers:
            try:
                layers[identifier] = Sdf.Layer.FindOrOpen(identifier)
            except Exception:  # noqa: BLE001 - unreadable: counted as nothing here
                layers[identifier] = None
        return layers[identifier]

    def count(layer: Sdf.Layer, spec: Sdf.PrimSpec, depth: int) -> int:
        key = (layer.identifier, str(spec.path))
        if key in memo:
            return memo[key]
        if key in busy or depth > 256:
            return limit + 1  # a cycle or absurd depth: the composer would refuse or crawl
        busy.add(key)
        total = 1
        children = list(spec.nameChildren) + [v.primSpec for vs in spec.variantSets for v in vs.variants]
        for child in children:
            total += count(layer, child, depth + 1)
            if total > limit:
                break
        for op_name in ("referenceList", "payloadList"):
            if total > limit:
                break
            for item in getattr(spec, op_name).GetAddedOrExplicitItems():
                target_layer = layer
                if item.assetPath:
                    target_layer = layer_of(layer.ComputeAbsolutePath(item.assetPath))
                if target_layer is None:
                    continue
                prim_path = item.primPath
                if prim_path.isEmpty:
                    default = target_layer.defaultPrim
                    prim_path = Sdf.Path.absoluteRootPath.AppendChild(default) if default else Sdf.Path()
                target = target_layer.GetPrimAtPath(prim_path) if not prim_path.isEmpty else None
                if target is not None:
                    total += count(target_layer, target, depth + 1)
                if total > limit:
                    break
        busy.discard(key)
        memo[key] = min(total, limit + 1)
        return memo[key]

    root = layer_of(str(path))
    if root is None:
        return 0
    total = 0
    for spec in root.rootPrims:
        total += count(root, spec, 0)
        if total > limit:
            return limit + 1
    return total
