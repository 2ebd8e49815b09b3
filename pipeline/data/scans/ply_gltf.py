"""PLY, GLB and glTF scans, read with trimesh (``process=False``; glTF node transforms applied)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.scans.common import DEFAULT_KD, MAX_TEXTURE_PIXELS, ScanError, _find_referenced
from pipeline.data.scans.records import _MeshData
from pipeline.data.scans.textures import _build_atlas, _pil_to_rgb, _Tile


def _ply_header(path: Path) -> tuple[list[str], dict[str, int]]:
    """``comment TextureFile <name>`` entries and ``element <name> <count>`` counts of a PLY header."""
    refs: list[str] = []
    counts: dict[str, int] = {}
    try:
        with path.open("rb") as fh:
            for _ in range(500):
                raw = fh.readline()
                if not raw or raw.strip() == b"end_header":
                    break
                words = raw.decode("latin1").split(None, 2)
                if len(words) == 3 and words[0] == "comment" and words[1].lower() == "texturefile":
                    refs.append(words[2].strip())
                elif len(words) == 3 and words[0] == "element" and words[2].strip().isdigit():
                    counts[words[1]] = int(words[2])
    except OSError:
        pass
    return refs, counts


def _ply_texture_refs(path: Path) -> list[str]:
    """``comment TextureFile <name>`` entries of a PLY header."""
    return _ply_header(path)[0]


def _gltf_uris(path: Path) -> list[str]:
    """External buffer/image URIs of a ``.gltf`` JSON file (data: URIs excluded)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return []
    uris = []
    for key in ("buffers", "images"):
        for item in doc.get(key, []) if isinstance(doc, dict) else []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:"):
                uris.append(uri)
    return uris


def _trimesh_tile(mesh: Any) -> tuple[_Tile | None, np.ndarray | None, np.ndarray | None, str]:
    """Colour of one trimesh geometry: (tile, per-vertex uv, per-vertex colours, warning)."""
    from trimesh.visual.color import ColorVisuals
    from trimesh.visual.texture import TextureVisuals

    visual = mesh.visual
    if isinstance(visual, TextureVisuals):
        material = visual.material
        image = getattr(material, "baseColorTexture", None)
        factor = getattr(material, "baseColorFactor", None)
        if image is None:
            image = getattr(material, "image", None)
        scale = np.ones(3, np.float32)
        if factor is not None:
            scale = np.asarray(factor, np.float32)[:3] / 255.0
        uv = None if visual.uv is None else np.asarray(visual.uv, np.float64)
        if image is not None and uv is not None and len(uv) == len(mesh.vertices):
            rgb = _pil_to_rgb(image) * scale
            return _Tile(image=rgb.astype(np.float32)), uv, None, ""
        if factor is not None:
            return _Tile(color=tuple(float(c) for c in scale)), None, None, ""
        diffuse = getattr(material, "diffuse", None)
        if diffuse is not None:
            return _Tile(color=tuple(float(c) / 255.0 for c in np.asarray(diffuse)[:3])), None, None, ""
        return None, None, None, ""
    if isinstance(visual, ColorVisuals):
        if visual.kind == "vertex":
            return None, None, np.asarray(visual.vertex_colors, np.float32)[:, :3] / 255.0, ""
        if visual.kind == "face":
            return None, None, None, "face colours are not supported and were ignored"
    return None, None, None, ""


def read_trimesh(path: str | Path, root: str | Path | None = None) -> _MeshData:
    """Read a PLY, GLB or glTF file with trimesh (``process=False``), node transforms applied.

    Raises:
        ScanError: unreadable or truncated file, no triangle geometry, missing texture file.
    """
    import trimesh

    path = Path(path)
    root = Path(root) if root is not None else path.parent
    files = [path]
    suffix = path.suffix.lower()
    refs = _ply_texture_refs(path) if suffix == ".ply" else _gltf_uris(path) if suffix == ".gltf" else []
    for ref in refs:
        found = _find_referenced(ref, path.parent, root)
        if found is None:
            field_name = "TextureFile" if suffix == ".ply" else "uri"
            raise ScanError(path, field_name, f"referenced file {ref!r} not found")
        files.append(found)
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as err:  # trimesh raises many types on malformed input
        raise ScanError(
            path, "file", f"not a readable {suffix[1:].upper()} file ({type(err).__name__}: {err})"
        ) from err
    if isinstance(loaded, trimesh.Scene):
        geometries = loaded.dump(concatenate=False)
    else:
        geometries = [loaded]
    meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if not meshes:
        raise ScanError(path, "faces", "no faces (a point cloud, or a file truncated before its faces)")
    if suffix == ".ply":  # trimesh reads a cut-off ASCII PLY without complaint: compare with the header
        declared = _ply_header(path)[1]
        for element, have in (("vertex", len(meshes[0].vertices)), ("face", len(meshes[0].faces))):
            if element in declared and have < declared[element]:
                raise ScanError(
                    path, "file", f"the header declares {declared[element]} {element} records, only {have} were read "
                    "(truncated file?)"
                )  # fmt: skip
    warnings: list[str] = []
    parts = []
    for mesh in meshes:
        tile, uv, vcol, warn = _trimesh_tile(mesh)
        if warn:
            warnings.append(warn)
        parts.append((np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), tile, uv, vcol))
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    vertices = np.concatenate([p[0] for p in parts])
    faces = np.concatenate([p[1] + off for p, off in zip(parts, offsets, strict=True)])
    data = _MeshData(vertices=vertices, faces=faces, files=files, warnings=warnings)
    if all(p[4] is not None for p in parts):
        data.vertex_colors = np.clip(np.concatenate([p[4] for p in parts]), 0, 1).astype(np.float32)
    elif any(p[2] is not None for p in parts):
        tiles: list[_Tile] = []
        face_tile_parts, uv_parts, uvf_parts = [], [], []
        uv_offset = 0
        for _vertices, faces_i, tile, uv, vcol in parts:
            if tile is None:
                color = (DEFAULT_KD,) * 3 if vcol is None else tuple(float(c) for c in vcol.mean(axis=0))
                data.warnings.append("a part without a texture got a solid colour in the atlas")
                tile = _Tile(color=color)
            face_tile_parts.append(np.full(len(faces_i), len(tiles)))
            tiles.append(tile)
            if uv is not None:
                uv_parts.append(uv)
                uvf_parts.append(faces_i + uv_offset)
                uv_offset += len(uv)
            else:
                uvf_parts.append(np.full_like(faces_i, -1))
        uvs = np.concatenate(uv_parts) if uv_parts else None
        total = sum(t.pixels().shape[0] * t.pixels().shape[1] for t in tiles)
        if total > MAX_TEXTURE_PIXELS:
            raise ScanError(path, "textures", f"{total} texture pixels in all is more than {MAX_TEXTURE_PIXELS}")
        data.texture, data.uvs, data.uv_faces = _build_atlas(
            tiles, np.concatenate(face_tile_parts), uvs, np.concatenate(uvf_parts)
        )
    return data
