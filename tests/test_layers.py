"""Layers that read top-down: no module of ``pipeline/`` or ``exporters/`` imports a layer above its own.

Every module is parsed with `ast` (never imported); module-level, function-level and
``TYPE_CHECKING`` imports all count. Each module maps to one layer of `LAYERS` by its longest
dotted prefix. An import is allowed inside the importer's own layer and into any lower layer;
an import into a higher layer, or sideways into another layer of the same rank, is a violation.
Three more rules:

- the runner is generic: it reaches the stages only through the ``pipeline.stages`` package (the
  `BUILTIN_STAGES` table the stage registry reads), never a stage module;
- ``exporters/``, ``pipeline/validation/`` and ``pipeline/geometry/`` (which the exporters import)
  never import torch;
- no import cycle between modules of ``pipeline/validation/``.

The runner package spans two layers: its stage API (``runner.stage``, ``runner.cache``,
``runner.asset_io``: what stages subclass and call, re-exported by `pipeline.api`) lies below the
stages; the batch machinery (graph, registry, executors, batch) lies above them. Training lies
above the runner, so inference never needs training code (checkpoints are read by
`pipeline.model.checkpoint`).

Run ``python tests/test_layers.py`` to print the import graph between packages (distinct module
pairs per package pair) and every violation; it exits 1 when there is one.
"""

from __future__ import annotations

import ast
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pipeline", "exporters")

# (layer, rank, dotted prefixes); a higher rank may import a lower one. Top first.
LAYERS: list[tuple[str, int, tuple[str, ...]]] = [
    ("testing", 100, ("pipeline.testing",)),  # test support: nothing in production imports it
    ("cli", 90, ("pipeline.cli", "pipeline.__main__")),
    ("benchmarks", 88, ("pipeline.benchmarks",)),  # `ganhead bench`: every bench, named by dotted path
    ("api", 85, ("pipeline.api",)),  # the stable facade for stage and rule authors
    ("eval", 82, ("pipeline.eval",)),  # above model/geometry; uses training's fit targets
    ("training", 80, ("pipeline.training",)),  # needs model and data; nothing below imports it
    ("runner", 70, ("pipeline.runner",)),  # batch, graph, registry, executors, manifest
    ("config", 65, ("pipeline.config",)),  # assembled from the stages' Settings: above them, below the runner
    ("stages", 60, ("pipeline.stages",)),
    # the stage API (re-exported by pipeline.api) that stages are written against: generic, below them
    ("stage-api", 55, ("pipeline.runner.stage", "pipeline.runner.cache", "pipeline.runner.asset_io")),
    ("build", 50, ("pipeline.build",)),
    ("preview", 50, ("pipeline.preview",)),
    ("delivery", 50, ("pipeline.delivery",)),  # crowd scene, manifest CSV, review page (after the avatars)
    ("head_asset", 45, ("pipeline.head_asset",)),
    ("data", 40, ("pipeline.data",)),  # needs the head model
    ("model", 35, ("pipeline.model",)),
    ("exporters", 30, ("exporters",)),  # numpy + pxr: never torch or model
    ("validation", 30, ("pipeline.validation",)),  # torch-free CI gate
    ("geometry", 20, ("pipeline.geometry",)),  # numpy in, numpy out
    ("animation", 20, ("pipeline.animation",)),
    ("render", 25, ("pipeline.render",)),  # above geometry: it shades with its vertex normals
    ("base", 0, ("pipeline.asset", "pipeline.asset_names", "pipeline.errors", "pipeline.atomic", "pipeline.fileperm")),
    ("base", 0, ("pipeline.console",)),  # the one stderr console (the CLI and data's progress bars)
]
BASE_EXACT = {"pipeline": ("base", 0)}  # the root package (``__version__``) only, not its subpackages
TORCH_FREE = ("exporters", "pipeline.validation", "pipeline.geometry")
CYCLE_FREE = "pipeline.validation"

# Known violations whose fix touches files other engineers are editing now; each names its follow-up.
# Printed when they no longer occur, so a fixed one can be dropped.
ALLOWED: dict[tuple[str, str], str] = {}


def module_files() -> dict[str, Path]:
    """Dotted module name → file, for every ``.py`` under `SOURCES`."""
    out = {}
    for top in SOURCES:
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def imports_of(name: str, path: Path, known: set[str]) -> list[tuple[str, int]]:
    """(imported module, line) for every import of ours in the file (``from pkg import sub`` → ``pkg.sub``)."""
    is_package = path.name == "__init__.py"
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in known else module for a in node.names]
        else:
            continue
        for target in targets:
            if target.split(".")[0] in (*SOURCES, "torch"):
                found.append((target, node.lineno))
    return found


def layer_of(module: str) -> tuple[str, int] | None:
    """The (layer, rank) of a dotted module name: its longest matching prefix in `LAYERS`."""
    if module in BASE_EXACT:
        return BASE_EXACT[module]
    best = None
    for layer, rank, prefixes in LAYERS:
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > best[0]):
                best = (len(prefix), layer, rank)
    return None if best is None else (best[1], best[2])


def package_of(module: str) -> str:
    """The package shown in the graph: ``exporters`` or ``pipeline.<first part>``."""
    parts = module.split(".")
    return "exporters" if parts[0] == "exporters" else ".".join(parts[:2])


def import_edges() -> dict[tuple[str, str], list[int]]:
    """(importer, imported) → lines, over every module of ours (torch imports included)."""
    files = module_files()
    edges: dict[tuple[str, str], list[int]] = {}
    for name, path in files.items():
        for target, line in imports_of(name, path, set(files)):
            lines = edges.setdefault((name, target), [])
            if line not in lines:
                lines.append(line)
    return edges


def _where(edge: tuple[str, str], edges: dict[tuple[str, str], list[int]]) -> str:
    path = module_files()[edge[0]].relative_to(ROOT)
    return f"{edge[0]} → {edge[1]}  ({path}:{','.join(map(str, edges[edge]))})"


def layer_violations(edges: dict[tuple[str, str], list[int]]) -> tuple[list[str], list[str]]:
    """(violations, allowed ones that occurred): upward, sideways, generic-runner and torch rules."""
    bad, allowed = [], []
    for edge in sorted(edges):
        importer, imported = edge
        src = layer_of(importer)
        why = None
        if src is None:
            why = f"{importer} has no layer in LAYERS"
        elif imported.split(".")[0] == "torch":
            if any(importer == p or importer.startswith(p + ".") for p in TORCH_FREE):
                why = "torch in a torch-free package"
        else:
            dst = layer_of(imported)
            if dst is None:
                why = f"{imported} has no layer in LAYERS"
            elif src[0] != dst[0] and dst[1] > src[1]:
                why = f"upward: {src[0]} ({src[1]}) imports {dst[0]} ({dst[1]})"
            elif src[0] != dst[0] and dst[1] == src[1]:
                why = f"sideways: peers {src[0]} and {dst[0]} (rank {src[1]})"
            elif src[0] == "runner" and imported.startswith("pipeline.stages."):
                why = "the runner imports a stage module (only the pipeline.stages registry table)"
        if why is None:
            continue
        if edge in ALLOWED:
            allowed.append(f"{_where(edge, edges)}: {why} [allowed: {ALLOWED[edge]}]")
        else:
            bad.append(f"{_where(edge, edges)}: {why}")
    return bad, allowed


def cycles(edges: dict[tuple[str, str], list[int]], package: str = CYCLE_FREE) -> list[str]:
    """Every import edge that lies on a cycle between modules of ``package`` (strongly connected parts)."""
    inside = lambda m: m == package or m.startswith(package + ".")  # noqa: E731
    graph: dict[str, set[str]] = {}
    for a, b in edges:
        if inside(a) and inside(b) and a != b:
            graph.setdefault(a, set()).add(b)

    def reach(start: str) -> set[str]:
        seen, todo = set(), [start]
        while todo:
            for nxt in graph.get(todo.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    reachable = {m: reach(m) for m in graph}
    return [
        f"{_where((a, b), edges)}: import cycle ({b} leads back to {a})"
        for a in sorted(graph)
        for b in sorted(graph[a])
        if a in reachable.get(b, ())
    ]


def package_graph(edges: dict[tuple[str, str], list[int]]) -> Counter:
    """(importer package, imported package) → distinct module pairs, between different packages."""
    counts: Counter = Counter()
    for a, b in edges:
        if b.split(".")[0] != "torch" and package_of(a) != package_of(b):
            counts[package_of(a), package_of(b)] += 1
    return counts


def report() -> tuple[str, int]:
    """The printed graph and violations, and how many violations there are."""
    edges = import_edges()
    bad, allowed = layer_violations(edges)
    bad += cycles(edges)

    def pairs(found: list[str]) -> set[tuple[str, str]]:
        return {(package_of(v.split(" → ")[0]), package_of(v.split(" → ")[1].split()[0])) for v in found}

    bad_pairs, allowed_pairs = pairs(bad), pairs(allowed)
    lines = ["import graph between packages (distinct module pairs; ! = a violation, ~ = an allowed one):"]
    for (a, b), n in sorted(package_graph(edges).items()):
        mark = "!" if (a, b) in bad_pairs else "~" if (a, b) in allowed_pairs else " "
        lines.append(f"  {mark} {a:24s} → {b:24s} {n:3d}")
    lines.append(f"violations: {len(bad)}")
    lines += [f"  {v}" for v in bad]
    lines.append(f"allowed (follow-ups): {len(allowed)}")
    lines += [f"  {v}" for v in allowed]
    seen = {line.split(" → ")[0].strip() + " → " + line.split(" → ")[1].split()[0] for line in allowed}
    stale = [f"{a} → {b}" for a, b in ALLOWED if f"{a} → {b}" not in seen]
    if stale:
        lines.append("allow-list entries that no longer occur (drop them): " + ", ".join(stale))
    return "\n".join(lines), len(bad)


def test_every_module_has_a_layer() -> None:
    missing = sorted({m for m in module_files() if layer_of(m) is None})
    assert not missing, "modules without a layer in LAYERS: " + ", ".join(missing)


def test_no_module_imports_a_layer_above_its_own() -> None:
    bad, _ = layer_violations(import_edges())
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_validation_modules_import_no_cycle() -> None:
    bad = cycles(import_edges())
    assert not bad, "import cycles in pipeline.validation:\n" + "\n".join(bad)


if __name__ == "__main__":
    text, n_bad = report()
    print(text)
    sys.exit(1 if n_bad else 0)
