"""Dataset layouts (ours with ``index.csv``, FaceVerse as GANHead reads it): `list_dataset` and
`iter_dataset`.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from pipeline.data.scans.common import (
    INDEX_COLUMNS,
    MESH_SUFFIXES,
    PARAM_SUFFIXES,
    SAFE_ID,
    ScanError,
    SkippedScan,
    _find_referenced,
    _inside,
    is_safe_id,
)
from pipeline.data.scans.load import load_scan
from pipeline.data.scans.obj import _map_filename
from pipeline.data.scans.ply_gltf import _gltf_uris, _ply_texture_refs
from pipeline.data.scans.records import Scan


@dataclass(frozen=True)
class ScanEntry:
    """A scan found in a dataset folder (not read yet).

    Attributes:
        id: safe scan id.
        index: position in the dataset (index.csv order, else sorted folder names).
        mesh_path: the mesh file.
        params_path: the FLAME parameter file, or None.
        layout: ``"ganhead"`` or ``"faceverse"``.
        root: the dataset folder (referenced files must stay inside it).
        identity, expression, hair_family: the index.csv columns ("" when absent).
    """

    id: str
    index: int
    mesh_path: Path
    params_path: Path | None
    layout: str
    root: Path
    identity: str = ""
    expression: str = ""
    hair_family: str = ""

    def load(self, check_inside: bool = True) -> Scan:
        """`load_scan` of this entry."""
        return load_scan(
            self.mesh_path, self.params_path, scan_id=self.id, layout=self.layout, root=self.root,
            check_inside=check_inside,
        )  # fmt: skip

    def files(self) -> list[Path]:
        """The files this scan is made of, found without reading the mesh (for content hashes).

        Mesh, MTL libraries and their textures (OBJ), texture files (PLY), external buffers and
        images (glTF), and the FLAME parameter file; referenced files that do not exist are left
        out (loading the scan reports them).
        """
        out = [self.mesh_path]
        suffix = self.mesh_path.suffix.lower()
        base = self.mesh_path.parent
        if suffix == ".obj":
            try:
                raw = self.mesh_path.read_bytes()
            except OSError:
                raw = b""
            for match in re.finditer(rb"^[ \t]*mtllib[ \t]+(.+?)[ \t]*\r?$", raw, re.M):
                lib = match.group(1).decode("utf-8", "replace")
                found = _find_referenced(lib, base, self.root)
                for mtl in [found] if found else [_find_referenced(n, base, self.root) for n in lib.split()]:
                    if mtl is None:
                        continue
                    out.append(mtl)
                    try:
                        text = mtl.read_text(encoding="utf-8", errors="replace")
                    except OSError:
                        continue
                    for line in text.splitlines():
                        parts = line.split()
                        if parts and parts[0].lower() == "map_kd":
                            tex = _find_referenced(_map_filename(parts[1:]), mtl.parent, self.root)
                            if tex is not None:
                                out.append(tex)
        elif suffix in (".ply", ".gltf"):
            refs = _ply_texture_refs(self.mesh_path) if suffix == ".ply" else _gltf_uris(self.mesh_path)
            out.extend(p for p in (_find_referenced(r, base, self.root) for r in refs) if p is not None)
        if self.params_path is not None:
            out.append(self.params_path)
        return list(dict.fromkeys(out))


@dataclass(frozen=True)
class DatasetListing:
    """What `list_dataset` found: the scans to read and those already skipped (bad ids, missing files)."""

    root: Path
    layout: str
    entries: list[ScanEntry]
    skipped: list[SkippedScan]


@dataclass(frozen=True)
class DatasetScan:
    """One result of `iter_dataset`: a loaded scan, or why it was skipped.

    Attributes:
        id: the scan id as found.
        entry: the dataset entry, or None when the id itself was rejected.
        scan: the loaded scan, or None when skipped.
        skipped: the reason, or None when loaded.
    """

    id: str
    entry: ScanEntry | None
    scan: Scan | None
    skipped: SkippedScan | None


def _read_index(index_path: Path) -> list[dict[str, str]]:
    from pipeline.errors import UserError

    try:
        with index_path.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or "id" not in [c.strip() for c in reader.fieldnames]:
                raise UserError(f"{index_path}: id: missing column (expected {','.join(INDEX_COLUMNS)})")
            return [{(k or "").strip(): (v or "").strip() for k, v in row.items() if k is not None} for row in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise UserError(f"{index_path}: not a readable CSV file ({err})") from err


def _pick(folder: Path, names: list[str]) -> Path | None:
    try:
        present = {p.name.lower(): p for p in folder.iterdir() if p.is_file()}
    except OSError:
        return None
    for name in names:
        if name.lower() in present:
            return present[name.lower()]
    return None


def list_dataset(root: str | Path) -> DatasetListing:
    """Find the scans of a dataset folder (ours or the FaceVerse layout) without reading them.

    Raises:
        UserError: the folder does not exist, or its index.csv has no ``id`` column.
    """
    from pipeline.errors import UserError

    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: dataset folder not found")
    faceverse = (root / "faceverse_dataset").is_dir()
    layout = "faceverse" if faceverse else "ganhead"
    scans_dir = root / "faceverse_dataset" if faceverse else root
    params_dir = root / "flame_params" if faceverse else None
    index_path = root / "index.csv"
    rows: list[dict[str, str]]
    if index_path.is_file():
        rows = _read_index(index_path)
        origin = index_path
    else:
        names = sorted(p.name for p in scans_dir.iterdir() if p.is_dir() and not p.name.startswith((".", "_")))
        rows = [{"id": n} for n in names]
        origin = scans_dir
    entries: list[ScanEntry] = []
    skipped: list[SkippedScan] = []
    seen: set[str] = set()
    for row_no, row in enumerate(rows, 1):
        scan_id = row.get("id", "")
        where = f"row {row_no}: id" if origin == index_path else "id"
        if not is_safe_id(scan_id):
            what = f"{scan_id!r} is not a safe scan id ({SAFE_ID.pattern}, no '..', no path separators)"
            skipped.append(
                SkippedScan(scan_id, str(origin if origin == index_path else scans_dir / scan_id), where, what)
            )
            continue
        if scan_id in seen:
            skipped.append(SkippedScan(scan_id, str(origin), where, f"duplicate id {scan_id!r}"))
            continue
        seen.add(scan_id)
        folder = scans_dir / scan_id
        if not folder.is_dir():
            skipped.append(SkippedScan(scan_id, str(folder), "folder", "not found"))
            continue
        if not _inside(folder, root):
            skipped.append(SkippedScan(scan_id, str(folder), "folder", "resolves outside the dataset folder"))
            continue
        mesh = _pick(folder, [scan_id + s for s in MESH_SUFFIXES])
        if mesh is None:
            others = sorted(p.name for p in folder.iterdir() if p.is_file() and p.stem == scan_id)
            others = [
                n for n in others if Path(n).suffix.lower() not in (".mtl", ".png", ".jpg", ".jpeg", *PARAM_SUFFIXES)
            ]
            if others:
                what = f"unsupported mesh format {Path(others[0]).suffix!r} (expected {', '.join(MESH_SUFFIXES)})"
                skipped.append(SkippedScan(scan_id, str(folder / others[0]), "format", what))
            else:
                expected = ", ".join(scan_id + s for s in MESH_SUFFIXES)
                skipped.append(SkippedScan(scan_id, str(folder), "mesh", f"no mesh file (expected one of {expected})"))
            continue
        param_names = [f"{scan_id}_flame{s}" for s in PARAM_SUFFIXES]
        params = _pick(params_dir, param_names) if params_dir is not None and params_dir.is_dir() else None
        if params_dir is None:
            params = _pick(folder, param_names)
        if params is not None and not _inside(params, root):
            skipped.append(SkippedScan(scan_id, str(params), "flame", "resolves outside the dataset folder"))
            continue
        entries.append(
            ScanEntry(
                id=scan_id,
                index=row_no - 1,
                mesh_path=mesh,
                params_path=params,
                layout=layout,
                root=root,
                identity=row.get("identity", ""),
                expression=row.get("expression", ""),
                hair_family=row.get("hair_family", ""),
            )
        )
    return DatasetListing(root=root, layout=layout, entries=entries, skipped=skipped)


def iter_dataset(root: str | Path, *, check_inside: bool = True) -> Iterator[DatasetScan]:
    """Read every scan of a dataset folder in order; bad ones come back as skipped with a reason.

    Scans rejected while listing (bad ids, missing folders, unknown formats) come first, then
    each entry in dataset order. Nothing is raised for a bad scan; the caller collects
    ``result.skipped`` into its report.

    Raises:
        UserError: the folder does not exist, or its index.csv has no ``id`` column.
    """
    listing = list_dataset(root)
    for skip in listing.skipped:
        yield DatasetScan(skip.id, None, None, skip)
    for entry in listing.entries:
        try:
            scan = entry.load(check_inside=check_inside)
        except ScanError as err:
            yield DatasetScan(entry.id, entry, None, SkippedScan.from_error(entry.id, err))
        else:
            yield DatasetScan(entry.id, entry, scan, None)
