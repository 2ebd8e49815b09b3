"""The OBJ + MTL reader: positions keep their own topology, polygons are fan-triangulated,
negative indices, vertex colours and several materials are supported.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.data.scans.common import DEFAULT_KD, MAX_TEXTURE_PIXELS, ScanError, _find_referenced
from pipeline.data.scans.records import _MeshData
from pipeline.data.scans.textures import _build_atlas, _Tile, read_texture


@dataclass
class _Material:
    name: str
    kd: tuple[float, float, float] | None = None
    map_kd: Path | None = None


_MAP_OPTION_ARGS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
                    "-mm": 2, "-texres": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3}  # fmt: skip


def _map_filename(tokens: list[str]) -> str:
    """The file name of a ``map_Kd [options] file`` statement (options and their numbers dropped)."""
    i = 0
    while i < len(tokens) and tokens[i].lower() in _MAP_OPTION_ARGS:
        n = _MAP_OPTION_ARGS[tokens[i].lower()]
        i += 1
        taken = 0
        while taken < n and i < len(tokens):
            if n == 3 and taken >= 1 and not re.match(r"^[-+]?[\d.]+(e[-+]?\d+)?$", tokens[i], re.I):
                break
            i += 1
            taken += 1
    return " ".join(tokens[i:])


def _parse_mtl(path: Path, root: Path, materials: dict[str, _Material]) -> None:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise ScanError(path, "file", f"not readable ({err})") from err
    current: _Material | None = None
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        key = parts[0].lower()
        if key == "newmtl":
            name = " ".join(parts[1:])
            current = materials.setdefault(name, _Material(name))
        elif current is None:
            continue
        elif key == "kd" and len(parts) >= 4:
            try:
                kd = tuple(float(x) for x in parts[1:4])
            except ValueError as err:
                raise ScanError(path, f"line {lineno}: Kd", f"expected 3 numbers, got {parts[1:4]}") from err
            if not all(math.isfinite(c) for c in kd):
                raise ScanError(path, f"line {lineno}: Kd", "contains NaN or Inf")
            current.kd = (float(kd[0]), float(kd[1]), float(kd[2]))
        elif key == "map_kd":
            ref = _map_filename(parts[1:])
            found = _find_referenced(ref, path.parent, root)
            if found is None:
                raise ScanError(path, "map_Kd", f"texture file {ref!r} not found")
            current.map_kd = found


_INT = re.compile(r"^[-+]?\d+$")


def _obj_index(token: str, count: int, path: Path, lineno: int, what: str) -> int:
    if not _INT.match(token):
        raise ScanError(path, f"line {lineno}", f"bad {what} index {token!r} (truncated file?)")
    i = int(token)
    if i == 0 or i > count or -i > count:
        raise ScanError(path, f"line {lineno}", f"{what} index {i} out of range 1..{count}")
    return i - 1 if i > 0 else count + i


def _obj_floats(rows: list[list[str]], path: Path, lines: list[int], what: str, n: int) -> np.ndarray:
    short = [i for i, r in enumerate(rows) if len(r) < n]
    if short:
        raise ScanError(path, f"line {lines[short[0]]}", f"a {what} record needs {n} numbers (truncated file?)")
    try:
        return np.array([r[:n] for r in rows], dtype=np.float64).reshape(-1, n)
    except ValueError:
        for i, r in enumerate(rows):
            try:
                [float(x) for x in r[:n]]
            except ValueError as err:
                raise ScanError(path, f"line {lines[i]}", f"{what}: not a number in {r[:n]}") from err
        raise


@dataclass
class ObjRecords:
    """An OBJ file's records as written: polygons are not triangulated, indices are 0-based.

    Attributes:
        v_rows, vt_rows: the numbers of each ``v`` / ``vt`` record, as text (`points`, `uvs`).
        v_lines, vt_lines: their line numbers, for messages.
        polygons: vertex indices of each ``f`` record.
        polygon_uvs: texture-coordinate indices of each ``f`` record, or None where it has none.
        polygon_materials: index into ``material_names`` of each ``f`` record (-1: no ``usemtl`` yet).
        polygon_groups: the ``g`` group each ``f`` record is in (``""`` before any).
        material_names: the ``usemtl`` names in order of first use.
        mtllibs: (line number, text) of each ``mtllib`` record.
    """

    v_rows: list[list[str]] = field(default_factory=list)
    v_lines: list[int] = field(default_factory=list)
    vt_rows: list[list[str]] = field(default_factory=list)
    vt_lines: list[int] = field(default_factory=list)
    polygons: list[list[int]] = field(default_factory=list)
    polygon_uvs: list[list[int] | None] = field(default_factory=list)
    polygon_materials: list[int] = field(default_factory=list)
    polygon_groups: list[str] = field(default_factory=list)
    material_names: list[str] = field(default_factory=list)
    mtllibs: list[tuple[int, str]] = field(default_factory=list)

    def points(self, path: Path) -> np.ndarray:
        """(V, 3) float64 vertex positions (file frame and units).

        Raises:
            ScanError: a record with too few numbers, or one that is not a number.
        """
        return _obj_floats(self.v_rows, path, self.v_lines, "vertex", 3)

    def uvs(self, path: Path) -> np.ndarray:
        """(T, 2) float64 texture coordinates.

        Raises:
            ScanError: a record with too few numbers, or one that is not a number.
        """
        return _obj_floats(self.vt_rows, path, self.vt_lines, "texture coordinate", 2)


def parse_obj_records(text: str, path: Path) -> ObjRecords:
    """The ``v``, ``vt``, ``f``, ``g``, ``usemtl`` and ``mtllib`` records of an OBJ text.

    Args:
        text: the file's text.
        path: the file, for messages.

    Raises:
        ScanError: a malformed face record (too few corners, mixed or bad index forms, an index out
            of range): what a truncated file shows.
    """
    rec = ObjRecords()
    mat_index: dict[str, int] = {}
    current = -1
    group = ""
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line or line[0] == "#":
            continue
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            rec.v_rows.append(parts[1:])
            rec.v_lines.append(lineno)
        elif key == "vt":
            rec.vt_rows.append(parts[1:])
            rec.vt_lines.append(lineno)
        elif key == "f":
            tokens = parts[1:]
            if len(tokens) < 3:
                raise ScanError(
                    path, f"line {lineno}", f"a face needs at least 3 vertices, got {len(tokens)} (truncated file?)"
                )
            split = [t.split("/") for t in tokens]
            form = (len(split[0]), len(split[0]) > 1 and split[0][1] != "")
            if any((len(s), len(s) > 1 and s[1] != "") != form for s in split):
                raise ScanError(path, f"line {lineno}", "mixed vertex reference forms in one face (truncated file?)")
            if form[0] > 3 or (form[0] == 3 and any(s[2] == "" for s in split)):
                raise ScanError(path, f"line {lineno}", f"bad vertex reference {tokens} (truncated file?)")
            count, uv_count = len(rec.v_rows), len(rec.vt_rows)
            rec.polygons.append([_obj_index(s[0], count, path, lineno, "vertex") for s in split])
            uvs = [_obj_index(s[1], uv_count, path, lineno, "texture") for s in split] if form[1] else None
            rec.polygon_uvs.append(uvs)
            rec.polygon_materials.append(current)
            rec.polygon_groups.append(group)
        elif key == "g":
            group = parts[1] if len(parts) > 1 else ""
        elif key == "usemtl":
            name = " ".join(parts[1:])
            if name not in mat_index:
                mat_index[name] = len(rec.material_names)
                rec.material_names.append(name)
            current = mat_index[name]
        elif key == "mtllib":
            rec.mtllibs.append((lineno, line.split(None, 1)[1].strip() if len(parts) > 1 else ""))
    return rec


def read_obj(path: str | Path, root: str | Path | None = None) -> _MeshData:
    """Read an OBJ with its materials and textures (file frame and units).

    Args:
        path: the ``.obj`` file.
        root: folder that referenced files must stay inside (default: the OBJ's folder).

    Raises:
        ScanError: malformed records (also from a truncated file), missing MTL or texture files.
    """
    path = Path(path)
    root = Path(root) if root is not None else path.parent
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as err:
        raise ScanError(path, "file", f"not readable ({err})") from err
    rec = parse_obj_records(text, path)
    v_rows, mtllibs, mat_names = rec.v_rows, rec.mtllibs, rec.material_names
    fv: list[int] = []
    ft: list[int] = []
    fmat: list[int] = []
    for vids, tids, material in zip(rec.polygons, rec.polygon_uvs, rec.polygon_materials, strict=True):
        for k in range(1, len(vids) - 1):  # fan triangulation
            fv.extend((vids[0], vids[k], vids[k + 1]))
            ft.extend((tids[0], tids[k], tids[k + 1]) if tids is not None else (-1, -1, -1))
            fmat.append(material)
    any_uv = any(t is not None for t in rec.polygon_uvs)
    if not v_rows:
        raise ScanError(path, "vertices", "no vertex records (not an OBJ file?)")
    coords = rec.points(path)
    data = _MeshData(vertices=coords, faces=np.asarray(fv, np.int64).reshape(-1, 3), files=[path])
    if len(data.faces) == 0:
        raise ScanError(path, "faces", "no faces (a point cloud, or a file truncated before its faces)")
    last = text.rstrip("\r\n").rsplit("\n", 1)[-1].split(None, 1)
    if not text.endswith(("\n", "\r")) and last and last[0] in ("v", "vt", "vn", "f"):
        unused = len(coords) - len(np.unique(data.faces))
        if unused > max(1, 0.001 * len(coords)):
            raise ScanError(
                path, "file", f"ends inside a '{last[0]}' record and {unused} of {len(coords)} vertices are used by "
                "no face (truncated file?)"
            )  # fmt: skip
    if all(len(r) >= 6 for r in v_rows):
        colors = _obj_floats([r[3:6] for r in v_rows], path, rec.v_lines, "vertex colour", 3)
        if colors.max(initial=0) > 1.0:
            colors = colors / 255.0
        data.vertex_colors = np.clip(colors, 0, 1).astype(np.float32)
    materials: dict[str, _Material] = {}
    for lineno, lib in mtllibs:
        found = _find_referenced(lib, path.parent, root)
        names = [lib]
        if found is None and " " in lib:  # several libraries on one line
            names = lib.split()
        for name in names:
            mtl = found if len(names) == 1 else _find_referenced(name, path.parent, root)
            if mtl is None:
                raise ScanError(path, f"line {lineno}: mtllib", f"material file {name!r} not found")
            data.files.append(mtl)
            _parse_mtl(mtl, root, materials)
    used = sorted(set(fmat))
    face_mat = np.asarray(fmat, np.int64)
    tiles: list[_Tile] = []
    face_tile = np.zeros(len(face_mat), np.int64)
    textured_any = False
    for mat in used:
        material = materials.get(mat_names[mat]) if mat >= 0 else None
        if mat >= 0 and material is None and materials:
            data.warnings.append(f"material {mat_names[mat]!r} is not defined in the MTL files")
        if material is not None and material.map_kd is not None:
            textured_any = True
            tile = _Tile(image=read_texture(material.map_kd))
            if material.map_kd not in data.files:
                data.files.append(material.map_kd)
        elif material is not None and material.kd is not None:
            tile = _Tile(color=material.kd)
        else:
            tile = _Tile(color=(DEFAULT_KD,) * 3)
        face_tile[face_mat == mat] = len(tiles)
        tiles.append(tile)
    uv_faces = np.asarray(ft, np.int64).reshape(-1, 3)
    if textured_any:
        textured_faces = np.array([t.image is not None for t in tiles])[face_tile]
        missing = textured_faces & (uv_faces < 0).any(axis=1)
        if missing.any():
            raise ScanError(
                path, "faces", f"{int(missing.sum())} faces of a textured material have no texture coordinates"
            )
        uvs = rec.uvs(path) if any_uv else None
        total = sum(t.pixels().shape[0] * t.pixels().shape[1] for t in tiles)
        if total > MAX_TEXTURE_PIXELS:
            raise ScanError(path, "textures", f"{total} texture pixels in all is more than {MAX_TEXTURE_PIXELS}")
        data.texture, data.uvs, data.uv_faces = _build_atlas(tiles, face_tile, uvs, uv_faces)
    elif data.vertex_colors is None and any(t.color is not None for t in tiles) and materials:
        data.texture, data.uvs, data.uv_faces = _build_atlas(tiles, face_tile, None, None)
    return data
