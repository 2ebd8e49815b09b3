"""Make a LOD clean under third-party mesh validators before it is written (USD and glTF alike).

`clean_lod` returns a copy of a `LodMesh` in which

- points at exactly the same position (float32) are welded into one;
- faces that repeat a point or have zero area (`pipeline.geometry.mesh_check.ZERO_AREA`) are gone;
- within every part, an edge shared by more than two faces keeps only its two largest faces;
- within every part, a point whose faces form several fans (a "bowtie") is split into one point per
  fan (the copies carry the point's skin weights and blendshape offsets);
- points no face uses are gone, and the UV table holds each distinct value once (no repeated
  indexed ``primvars:st`` values, no unused ones).

Per-point arrays (points, normals, influences, blendshape offsets) follow their points; a
part keeps its faces. Frame and units are the asset's (metres, bind pose).
"""

from __future__ import annotations

import dataclasses
import weakref

import numpy as np

from pipeline.asset import BlendShape, LodMesh, PartMesh, split_parts
from pipeline.geometry.attributes import vertex_normals
from pipeline.geometry.mesh_check import boundary_edges, degenerate_faces, face_areas, nonmanifold_edges, vertex_fans
from pipeline.geometry.topology import unique_rows

MAX_PASSES = 4  # removing faces on a non-manifold edge can expose another; a few passes settle it


def _face_part_labels(lod: LodMesh) -> tuple[np.ndarray, list[str]]:
    names = [n for n, f in lod.face_parts.items() if len(f)]
    labels = np.zeros(lod.n_faces, np.int64)
    for i, name in enumerate(names):
        labels[np.asarray(lod.face_parts[name], np.int64)] = i
    return labels, names


def _weld(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Faces with every point replaced by the first point at exactly its position."""
    _, first, inverse = np.unique(points, axis=0, return_index=True, return_inverse=True)
    return first[inverse.reshape(-1)][faces]


def _drop_nonmanifold_edges(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool keep: an edge with more than two faces keeps two that wind consistently, the rest go.

    The kept pair is the largest face running the edge one way and the largest running it the
    other way (so the surface stays consistently oriented); with no such pair, the largest face.
    """
    keep = np.ones(len(faces), bool)
    bad = nonmanifold_edges(faces)
    if len(bad) == 0:
        return keep
    area = face_areas(points, faces)
    successor = np.roll(faces, -1, axis=1)
    for u, v in bad:
        on_edge = np.nonzero(np.any(faces == u, axis=1) & np.any(faces == v, axis=1) & keep)[0]
        if len(on_edge) <= 2:
            continue
        forward = np.any((faces[on_edge] == u) & (successor[on_edge] == v), axis=1)
        chosen = [group[np.argmax(area[group])] for group in (on_edge[forward], on_edge[~forward]) if len(group)]
        if len(chosen) == 1:
            chosen = [on_edge[np.argmax(area[on_edge])]]
        keep[on_edge] = False
        keep[chosen] = True
    return keep


def _split_bowties(faces: np.ndarray, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Give every extra fan of a point its own copy of the point.

    Returns:
        faces (F, 3) with the new points and extra (N,) int64: the point each new point copies
        (new points are numbered from ``n_points`` on).
    """
    vertex, fan = vertex_fans(faces)
    if len(vertex) == 0:
        return faces, np.zeros(0, np.int64)
    order = np.lexsort((fan, vertex))
    v_sorted, fan_sorted = vertex[order], fan[order]
    new_group = np.ones(len(order), bool)
    new_group[1:] = (v_sorted[1:] != v_sorted[:-1]) | (fan_sorted[1:] != fan_sorted[:-1])
    new_vertex = np.ones(len(order), bool)
    new_vertex[1:] = v_sorted[1:] != v_sorted[:-1]
    extra_fan = new_group & ~new_vertex  # a second, third, … fan of the same point
    if not extra_fan.any():
        return faces, np.zeros(0, np.int64)
    group_id = np.cumsum(new_group) - 1
    copies = np.nonzero(extra_fan)[0]
    copy_of_group = np.full(group_id[-1] + 1, -1, np.int64)
    copy_of_group[group_id[copies]] = n_points + np.arange(len(copies))
    corner_copy = copy_of_group[group_id]
    flat = faces.reshape(-1).copy()
    moved = corner_copy >= 0
    flat[order[moved]] = corner_copy[moved]
    return flat.reshape(-1, 3), v_sorted[copies]


def _remap_points(lod: LodMesh, faces: np.ndarray, source: np.ndarray) -> LodMesh:
    """The LOD with points ``source`` (new → old point) and ``faces`` in the new numbering."""
    shapes = []
    for shape in lod.blendshapes:
        where = np.full(lod.n_points, -1, np.int64)
        where[np.asarray(shape.point_indices, np.int64)] = np.arange(len(shape.point_indices))
        row = where[source]
        new_idx = np.nonzero(row >= 0)[0]
        shapes.append(
            BlendShape(
                shape.name,
                np.asarray(shape.offsets, np.float32)[row[new_idx]],
                new_idx.astype(np.int32),
                shape.group,
            )
        )
    return dataclasses.replace(
        lod,
        points=np.asarray(lod.points, np.float32)[source],
        faces=faces.astype(np.int32),
        joint_indices=lod.joint_indices[source],
        joint_weights=lod.joint_weights[source],
        normals=None if lod.normals is None else lod.normals[source],
        blendshapes=shapes,
    )


def _unique_uvs(uvs: np.ndarray, uv_faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The used UV values, each once (in first-use order), and the corners re-indexed into them."""
    values = np.asarray(uvs, np.float32)[np.asarray(uv_faces, np.int64).reshape(-1)]
    unique, first, inverse = np.unique(values, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return unique[order], rank[inverse.reshape(-1)].reshape(-1, 3).astype(np.int32)


# LOD → its cleaned copy while the LOD lives: the USD and the glTF exporter both clean the same
# LODs of an asset (LODs are not changed in place once made)
_cleaned: dict[int, tuple[weakref.ref, LodMesh]] = {}


def clean_lod(lod: LodMesh) -> LodMesh:
    """A copy of ``lod`` without zero-area faces, non-manifold edges or vertices, unused points or repeated UVs.

    Computed once per LOD object (`_cleaned`); the same LOD asked for again gets the same copy.
    """
    key = id(lod)
    known = _cleaned.get(key)
    if known is not None and known[0]() is lod:
        return known[1]
    cleaned = _clean(lod)
    _cleaned[key] = (weakref.ref(lod, lambda _ref, key=key: _cleaned.pop(key, None)), cleaned)
    return cleaned


def _clean(lod: LodMesh) -> LodMesh:
    points = np.asarray(lod.points, np.float32)
    labels, names = _face_part_labels(lod)
    faces = _weld(points, np.asarray(lod.faces, np.int64))
    keep = ~degenerate_faces(points, faces)
    faces, uv_faces, labels = faces[keep], np.asarray(lod.uv_faces, np.int64)[keep], labels[keep]
    extra = np.zeros(0, np.int64)
    for _ in range(MAX_PASSES):
        keep = np.ones(len(faces), bool)
        for part in range(max(len(names), 1)):
            idx = np.nonzero(labels == part)[0]
            keep[idx] = _drop_nonmanifold_edges(points, faces[idx])
        if keep.all():
            break
        faces, uv_faces, labels = faces[keep], uv_faces[keep], labels[keep]
    source = np.arange(lod.n_points, dtype=np.int64)
    for part in range(max(len(names), 1)):
        idx = np.nonzero(labels == part)[0]
        part_faces, extra = _split_bowties(faces[idx], len(source))
        faces[idx] = part_faces
        source = np.concatenate([source, source[extra]])
    used = np.zeros(len(source), bool)
    used[faces.reshape(-1)] = True
    renumber = np.cumsum(used) - 1
    out = _remap_points(dataclasses.replace(lod, points=points), renumber[faces], source[used])
    uvs, uv_faces = _unique_uvs(lod.uvs, uv_faces)
    face_parts = {name: np.nonzero(labels == i)[0].astype(np.int32) for i, name in enumerate(names)}
    return dataclasses.replace(out, uvs=uvs, uv_faces=uv_faces, face_parts=face_parts if names else {})


def export_parts(lod: LodMesh) -> list[PartMesh]:
    """The parts of a (cleaned) LOD as the exporters write them, each with its own normals.

    A part's normals are the area-weighted normals of its own faces
    (`pipeline.geometry.attributes.vertex_normals`), so they match the geometry the part mesh
    has; a point on the border of two parts gets each part's normal in that part's mesh.
    """
    out = []
    for piece in split_parts(lod):
        mesh = dataclasses.replace(piece.mesh, normals=vertex_normals(piece.mesh.points, piece.mesh.faces))
        out.append(PartMesh(piece.part, mesh, piece.source_points))
    return out


def open_reason(lod: LodMesh, piece: PartMesh, stated: str | None = None) -> str | None:
    """Why a part mesh is open (has boundary edges), for ``ganhead:openReason``; None when it is closed.

    Boundary edges the part shares with another part's faces are where one surface was split into
    parts (skin, hair and clothing of one shell); the others are the surface's own rim. ``stated``
    (``AvatarAsset.metadata["open_parts"][part]``) is added when the source says more.
    """
    rim = boundary_edges(piece.mesh.faces)
    if len(rim) == 0:
        return None
    in_lod = np.sort(np.asarray(piece.source_points, np.int64)[rim], axis=1)
    others = {name: f for name, f in lod.face_parts.items() if name != piece.part and len(f)}
    shared: dict[str, int] = {}
    on_border = np.zeros(len(in_lod), bool)
    for name, idx in others.items():
        f = np.asarray(lod.faces, np.int64)[np.asarray(idx, np.int64)]
        edges = unique_rows(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1))
        key = edges[:, 0] * (lod.n_points + 1) + edges[:, 1]
        hit = np.isin(in_lod[:, 0] * (lod.n_points + 1) + in_lod[:, 1], key)
        if hit.any():
            shared[name] = int(hit.sum())
            on_border |= hit
    parts = []
    if shared:
        borders = ", ".join(f"{n} ({k} edges)" for n, k in sorted(shared.items()))
        parts.append(f"open where it meets {borders}: one surface split into parts, each its own mesh")
    if (~on_border).any():
        parts.append(f"{int((~on_border).sum())} edges of the surface's own rim (cut or opening)")
    if stated:
        parts.append(stated)
    return "; ".join(parts)
