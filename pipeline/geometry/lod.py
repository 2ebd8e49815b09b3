"""Levels of detail: quadric simplification (fast-simplification) to triangle budgets, per part.

Every part (``skin``, ``left_eye``, ``right_eye``, …) is simplified on its own, so the eyes stay
separate closed meshes; a LOD's budget is shared between the parts by surface area (each part
keeps at least ``min_part_faces``). Each LOD carries a vertex map back to the full-resolution
source surface (the collapse replay of ``fast_simplification.replay_simplification``): which LOD
vertex every source vertex was collapsed into, and for every LOD vertex the collapsed source
vertex nearest to it. The source stays what textures are baked from.

Points may be in any frame (the build passes the model frame); LODs keep the source's frame.
Pure numpy + fast-simplification; no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import fast_simplification
import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from pipeline.geometry.extract import compact, face_areas, is_watertight
from pipeline.geometry.topology import unique_rows

MIN_PART_FACES = 16


@dataclass
class LodLevel:
    """One simplified level of a partitioned surface.

    Attributes:
        name: ``lod0`` (finest) … ``lodN``.
        points: (V, 3) float32, the source's frame.
        faces: (F, 3) int32, counter-clockwise seen from outside (as the source).
        part_ids: (F,) int32 index into ``part_names``.
        part_names: the source's part names.
        budget: the triangle budget asked for.
        source_vertex: (V,) int64 source vertex each LOD vertex stands for (the nearest of the
            source vertices collapsed into it).
        collapse_map: (V_src,) int64 LOD vertex each source vertex was collapsed into.
        watertight: the level is closed, manifold and consistently oriented.
    """

    name: str
    points: np.ndarray
    faces: np.ndarray
    part_ids: np.ndarray
    part_names: tuple[str, ...]
    budget: int
    source_vertex: np.ndarray
    collapse_map: np.ndarray
    watertight: bool = False

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    def part_faces(self) -> dict[str, np.ndarray]:
        """Part name → (F_k,) int32 face indices (parts without faces are left out)."""
        out = {}
        for i, name in enumerate(self.part_names):
            idx = np.nonzero(self.part_ids == i)[0].astype(np.int32)
            if idx.size:
                out[name] = idx
        return out


MIN_CLOSED_PART_SHARE = 0.03  # of a LOD's budget, for each separate closed part (eyeballs)


def part_budgets(areas: Sequence[float], budget: int, min_faces: int = MIN_PART_FACES) -> list[int]:
    """Share a triangle budget between parts by area.

    Args:
        areas: (P,) part surface areas; part 0 (the skin) takes what the others leave.
        budget: total triangles.
        min_faces: floor per part.

    Returns:
        P budgets summing to ``budget`` (when ``budget`` ≥ P · ``min_faces``).
    """
    a = np.asarray(areas, dtype=np.float64)
    total = float(a.sum())
    if a.size == 0:
        return []
    shares = [max(int(min_faces), int(round(budget * x / total))) if total > 0 else int(min_faces) for x in a[1:]]
    return [max(int(min_faces), int(budget) - sum(shares)), *shares]


def drop_fins(faces: np.ndarray) -> np.ndarray:
    """Which faces to keep after removing the folds quadric simplification can leave behind.

    A triangle present twice with opposite orientations (a zero-volume fin on an otherwise closed
    surface) is dropped in both copies; a triangle repeated with the same orientation keeps one.

    Args:
        faces: (F, 3) int triangles.

    Returns:
        (F,) bool, True for faces to keep.
    """
    f = np.asarray(faces, dtype=np.int64)
    if f.shape[0] == 0:
        return np.ones(0, dtype=bool)
    _, inverse, counts = unique_rows(np.sort(f, axis=1), return_inverse=True, return_counts=True)
    keep = np.ones(f.shape[0], dtype=bool)
    for group in np.nonzero(counts > 1)[0]:
        members = np.nonzero(inverse == group)[0]
        rot = [tuple(np.roll(f[m], -int(np.argmin(f[m])))) for m in members]
        forward = [m for m, r in zip(members, rot, strict=True) if r == rot[0]]
        backward = [m for m, r in zip(members, rot, strict=True) if r != rot[0]]
        keep[members] = False
        n_keep = len(forward) - len(backward)  # opposite pairs cancel
        chosen = forward if n_keep > 0 else backward
        for m in chosen[: min(abs(n_keep), 1)]:
            keep[m] = True
    return keep


def simplify_mesh(points: np.ndarray, faces: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quadric simplification of one mesh to ``target`` triangles, with the collapse map.

    Fins left by the simplifier are removed (`drop_fins`), and with them any vertex no face uses
    any more (the source vertices collapsed into it map to the nearest remaining vertex).

    Args:
        points: (V, 3) float vertices (every one referenced by a face).
        faces: (F, 3) int triangles.
        target: triangle budget; a mesh already within it is returned unchanged.

    Returns:
        (V', 3) float32 points, (F', 3) int32 faces and (V,) int64 LOD vertex per input vertex.
    """
    p = np.ascontiguousarray(points, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    if target >= f.shape[0] or f.shape[0] < 8:
        return p.copy(), f.copy(), np.arange(p.shape[0], dtype=np.int64)
    _, _, collapses = fast_simplification.simplify(p, f, target_count=int(target), return_collapses=True)
    out_p, out_f, mapping = fast_simplification.replay_simplification(p, f, collapses)
    out_p = np.asarray(out_p, dtype=np.float32)
    out_f = np.asarray(out_f, dtype=np.int64)
    mapping = np.asarray(mapping, dtype=np.int64)
    keep = drop_fins(out_f)
    if not keep.all():
        out_f = out_f[keep]
        used = np.zeros(out_p.shape[0], dtype=bool)
        used[out_f.reshape(-1)] = True
        remap = np.cumsum(used) - 1
        if not used.all():
            _, nearest = cKDTree(out_p[used]).query(out_p[~used])
            remap[~used] = nearest
        out_p, out_f, mapping = out_p[used], remap[out_f], remap[mapping]
    return out_p, out_f.astype(np.int32), mapping


def collapse_average(mapping: np.ndarray, n_out: int) -> sparse.csr_matrix:
    """(n_out, V) row-stochastic matrix averaging the source vertices collapsed into each LOD vertex.

    Args:
        mapping: (V,) int LOD vertex of each source vertex (`simplify_mesh`'s or `LodLevel.collapse_map`;
            -1 for a source vertex no face used, which then counts for nothing).
        n_out: LOD vertex count.

    Multiply per-source-vertex attributes (skin weights, blendshape offsets, colours) by it to get
    the LOD's; a LOD vertex nothing collapsed into gets zeros.
    """
    m_in = np.asarray(mapping, dtype=np.int64)
    n_in = m_in.shape[0]
    used = np.nonzero(m_in >= 0)[0]
    m = sparse.csr_matrix((np.ones(used.size), (m_in[used], used)), shape=(n_out, n_in))
    counts = np.asarray(m.sum(axis=1)).reshape(-1)
    return sparse.diags(1.0 / np.maximum(counts, 1.0)) @ m


def _nearest_collapsed(src: np.ndarray, lod: np.ndarray, collapse_map: np.ndarray) -> np.ndarray:
    """(V_lod,) int64: per LOD vertex, the nearest source vertex collapsed into it (kd-tree fallback)."""
    n_lod = lod.shape[0]
    valid = collapse_map >= 0
    ids = np.nonzero(valid)[0]
    target = collapse_map[ids]
    dist = np.linalg.norm(src[ids].astype(np.float64) - lod[target].astype(np.float64), axis=1)
    best = np.full(n_lod, np.inf)
    np.minimum.at(best, target, dist)
    closest = np.nonzero(dist == best[target])[0]  # ties: the first source vertex
    first = np.full(n_lod, closest.shape[0], dtype=np.int64)
    np.minimum.at(first, target[closest], np.arange(closest.shape[0], dtype=np.int64))
    out = np.full(n_lod, -1, dtype=np.int64)
    reached = first < closest.shape[0]
    out[reached] = ids[closest[first[reached]]]
    missing = np.nonzero(out < 0)[0]
    if missing.size:
        _, nearest = cKDTree(src).query(lod[missing])
        out[missing] = nearest
    return out


def simplify_parts(
    points: np.ndarray,
    faces: np.ndarray,
    part_ids: np.ndarray,
    n_parts: int,
    budget: int,
    min_part_faces: int = MIN_PART_FACES,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Simplify each part separately to its area share of ``budget``.

    Args:
        points: (V, 3) float vertices.
        faces: (F, 3) int triangles.
        part_ids: (F,) int part per face, in ``[0, n_parts)``. Parts that share vertices (skin,
            hair and clothing of one shell) are simplified together and their faces relabelled
            by the nearest source face; a closed part alone (an eyeball) keeps at least
            `MIN_CLOSED_PART_SHARE` of the budget, so it stays round.
        n_parts: number of parts.
        budget: total triangles.
        min_part_faces: floor per part.

    Returns:
        (V', 3) float32 points, (F', 3) int32 faces, (F',) int32 part ids and (V,) int64 LOD
        vertex per input vertex (-1 for vertices no face uses).
    """
    p = np.asarray(points, dtype=np.float32)
    f = np.asarray(faces, dtype=np.int64)
    parts = np.asarray(part_ids, dtype=np.int64)
    area = face_areas(p, f)
    groups = _vertex_sharing_groups(f, parts, n_parts, p.shape[0])
    group_area = [float(sum(area[parts == k].sum() for k in g)) for g in groups]
    shares = [max(min_part_faces, int(round(MIN_CLOSED_PART_SHARE * budget))) if len(g) == 1 and g[0] != 0 else 0
              for g in groups]  # fmt: skip
    budgets = part_budgets(group_area, budget, min_part_faces)
    raised = [max(b, s) for b, s in zip(budgets, shares, strict=True)]
    budgets = [max(min_part_faces, raised[0] - (sum(raised) - sum(budgets))), *raised[1:]]  # the shell pays
    out_p, out_f, out_part = [], [], []
    mapping = np.full(p.shape[0], -1, dtype=np.int64)
    offset = 0
    for group, target in zip(groups, budgets, strict=True):
        sel = np.isin(parts, group)
        if not sel.any():
            continue
        used = _used_points(f[sel], p.shape[0])
        sub_p, sub_f = compact(p, f[sel])
        lod_p, lod_f, sub_map = simplify_mesh(sub_p, sub_f, target)
        mapping[used] = sub_map + offset
        out_p.append(lod_p)
        out_f.append(lod_f + offset)
        if len(group) == 1:
            out_part.append(np.full(lod_f.shape[0], group[0], dtype=np.int32))
        else:  # parts that share a border are simplified as one shell, then labelled by the nearest source face
            from scipy.spatial import cKDTree

            src_faces = f[sel]
            tree = cKDTree(p[src_faces].mean(axis=1))
            _, nearest = tree.query(lod_p[lod_f].mean(axis=1))
            out_part.append(parts[sel][nearest].astype(np.int32))
        offset += lod_p.shape[0]
    if not out_p:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.int32), mapping
    return (
        np.concatenate(out_p).astype(np.float32),
        np.concatenate(out_f).astype(np.int32),
        np.concatenate(out_part),
        mapping,
    )


def _used_points(faces: np.ndarray, n_points: int) -> np.ndarray:
    """(K,) int64 ascending ids of the points ``faces`` use (``np.unique`` of them, without a sort)."""
    mark = np.zeros(n_points, dtype=bool)
    mark[np.asarray(faces, dtype=np.int64).reshape(-1)] = True
    return np.nonzero(mark)[0]


def _vertex_sharing_groups(faces: np.ndarray, parts: np.ndarray, n_parts: int, n_points: int) -> list[list[int]]:
    """Parts grouped by shared vertices (skin, hair and clothing of one shell together; each eyeball alone)."""
    owner = np.full(n_points, -1, np.int64)
    parent = list(range(n_parts))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for k in range(n_parts):
        verts = _used_points(faces[parts == k], n_points)
        if verts.size == 0:
            continue
        for other in np.unique(owner[verts]):
            if other >= 0:
                parent[find(int(other))] = find(k)
        owner[verts] = k
    groups: dict[int, list[int]] = {}
    for k in range(n_parts):
        groups.setdefault(find(k), []).append(k)
    return sorted(groups.values(), key=lambda g: g[0])


def build_lods(
    points: np.ndarray,
    faces: np.ndarray,
    part_ids: np.ndarray | None = None,
    part_names: Sequence[str] = ("skin",),
    budgets: Sequence[int] = (),
    *,
    min_part_faces: int = MIN_PART_FACES,
    cascade: bool = True,
) -> list[LodLevel]:
    """Simplify a surface to every budget, finest first.

    Args:
        points: (V, 3) float source vertices (the full-resolution surface).
        faces: (F, 3) int source triangles.
        part_ids: (F,) int part per face (None: one part); parts must not share vertices.
        part_names: names of the parts.
        budgets: triangle budgets, strictly decreasing (``lod.faces``; the config holds the default).
        min_part_faces: floor per part and LOD.
        cascade: simplify each LOD from the previous one (about 4× faster at the defaults) instead
            of from the source; the collapse maps are composed either way.

    Returns:
        One `LodLevel` per budget (``lod0`` …); ``n_faces`` is the count reached.
    """
    src = np.asarray(points, dtype=np.float32)
    src_f = np.asarray(faces, dtype=np.int32)
    parts = np.zeros(src_f.shape[0], np.int32) if part_ids is None else np.asarray(part_ids, dtype=np.int32)
    names = tuple(part_names)
    if any(b2 >= b1 for b1, b2 in zip(budgets, budgets[1:], strict=False)):
        raise ValueError(f"LOD budgets must be strictly decreasing, got {list(budgets)}")
    levels: list[LodLevel] = []
    cur_p, cur_f, cur_parts = src, src_f, parts
    cur_map = np.arange(src.shape[0], dtype=np.int64)
    for i, budget in enumerate(budgets):
        base_p, base_f, base_parts = (cur_p, cur_f, cur_parts) if cascade else (src, src_f, parts)
        lod_p, lod_f, lod_parts, step_map = simplify_parts(
            base_p, base_f, base_parts, len(names), int(budget), min_part_faces
        )
        if cascade:
            collapse = np.where(cur_map >= 0, step_map[np.maximum(cur_map, 0)], -1)
        else:
            collapse = step_map
        levels.append(
            LodLevel(
                name=f"lod{i}",
                points=lod_p,
                faces=lod_f,
                part_ids=lod_parts,
                part_names=names,
                budget=int(budget),
                source_vertex=_nearest_collapsed(src, lod_p, collapse),
                collapse_map=collapse,
                watertight=is_watertight(lod_f),
            )
        )
        cur_p, cur_f, cur_parts, cur_map = lod_p, lod_f, lod_parts, collapse
    return levels
