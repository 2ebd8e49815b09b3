"""Texture baking: albedo and tangent-space normal maps of a LOD from the full-resolution surface.

For every texel whose centre a chart covers, the texel's point on the LOD mesh (triangles
rasterised in UV space) is projected to the full-resolution source surface: its exact closest
point, found in libigl's bounding-box tree of the source (`locate`).
Fields are read there, either from a callable evaluated at the projected points or from
per-source-vertex values interpolated barycentrically (much cheaper when the field is a network:
the source has far fewer vertices than the textures have texels).

The normal map is tangent-space, OpenGL convention (+Y = +V = up in the image), relative to the
LOD's interpolated vertex normals, with MikkTSpace-style per-vertex tangents computed exactly as
the glTF exporter does (`pipeline.geometry.tangents.split_seams` + `vertex_tangents`), so a decoder
``n = normalize(x·T + y·B + z·N)``, ``B = w · cross(N, T)`` recovers the detail normal. Charts are
dilated by ``padding`` texels so bilinear filtering and mip-maps do not bleed across seams.

Images are (size, size, C) float32 in [0, 1], row 0 at the top (``v = 1``). Points may be in any
frame as long as the LOD, the source and the fields agree (the build uses the model frame).
Pure numpy, scipy and libigl; no I/O.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import igl
import numpy as np
from scipy import ndimage

from pipeline.geometry.defaults import BAKE_PADDING
from pipeline.geometry.tangents import split_seams, vertex_tangents

Field = Callable[[np.ndarray], np.ndarray]

FLAT_NORMAL = (0.5, 0.5, 1.0)
MAX_LATTICE = 64  # lattice subdivisions per LOD face at most


# ----------------------------------------------------------------------------- UV rasterisation


@dataclass
class TexelHits:
    """Texel centres inside UV triangles.

    Attributes:
        size: texture width = height, pixels.
        pixel: (K,) int64 flat texel index ``row * size + col`` (row 0 at the top, ``v = 1``).
        face: (K,) int64 face containing the texel centre.
        bary: (K, 3) float64 barycentric coordinates of the centre in that face.
    """

    size: int
    pixel: np.ndarray
    face: np.ndarray
    bary: np.ndarray

    def mask(self) -> np.ndarray:
        """(size, size) bool, texels with at least one hit."""
        out = np.zeros(self.size * self.size, dtype=bool)
        out[self.pixel] = True
        return out.reshape(self.size, self.size)


def rasterize_uv(uvs: np.ndarray, uv_faces: np.ndarray, size: int) -> TexelHits:
    """Scan-convert UV triangles: every texel whose centre a triangle covers.

    Half-open rule (a centre on a shared edge belongs to one side), so within one chart a texel
    is hit once, up to rounding on shared edges; overlapping charts hit a texel twice.

    Args:
        uvs: (T, 2) float UVs in [0, 1], origin bottom-left.
        uv_faces: (F, 3) int UV index per face corner.
        size: texture width = height, pixels.

    Returns:
        `TexelHits` in face order, row by row within a face; degenerate UV triangles hit nothing.
    """
    tri = np.asarray(uvs, dtype=np.float64)[np.asarray(uv_faces, dtype=np.int64)] * size
    tri[..., 1] = size - tri[..., 1]  # image rows grow downwards
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    den = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    ok = np.abs(den) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, den, 1.0), 0.0)
    m0 = np.stack([(b[:, 1] - c[:, 1]) * inv, (c[:, 0] - b[:, 0]) * inv], axis=1)
    m1 = np.stack([(c[:, 1] - a[:, 1]) * inv, (a[:, 0] - c[:, 0]) * inv], axis=1)
    r0 = np.clip(np.ceil(tri[:, :, 1].min(axis=1) - 0.5), 0, size).astype(np.int64)
    r1 = np.clip(np.ceil(tri[:, :, 1].max(axis=1) - 0.5), 0, size).astype(np.int64)
    n_rows = np.where(ok, np.maximum(r1 - r0, 0), 0)
    tid = np.repeat(np.arange(tri.shape[0]), n_rows)
    row = r0[tid] + np.arange(tid.shape[0]) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows)
    yc = row + 0.5
    xl = np.full(tid.shape[0], np.inf)
    xr = np.full(tid.shape[0], -np.inf)
    for e0, e1 in ((0, 1), (1, 2), (2, 0)):
        p, q = tri[tid, e0], tri[tid, e1]
        swap = (p[:, 1] > q[:, 1])[:, None]  # walk every edge upwards so both sides agree bit for bit
        lo, hi = np.where(swap, q, p), np.where(swap, p, q)
        cross = (lo[:, 1] <= yc) & (yc < hi[:, 1])
        t = (yc - lo[:, 1]) / np.where(cross, hi[:, 1] - lo[:, 1], 1.0)
        x = lo[:, 0] + t * (hi[:, 0] - lo[:, 0])
        xl = np.where(cross, np.minimum(xl, x), xl)
        xr = np.where(cross, np.maximum(xr, x), xr)
    good = np.isfinite(xl) & np.isfinite(xr)
    c0 = np.clip(np.ceil(np.where(good, xl, 0.0) - 0.5), 0, size).astype(np.int64)
    c1 = np.clip(np.ceil(np.where(good, xr, 0.0) - 0.5), 0, size).astype(np.int64)
    span = np.where(good, np.maximum(c1 - c0, 0), 0)
    rid = np.repeat(np.arange(tid.shape[0]), span)
    col = c0[rid] + np.arange(rid.shape[0]) - np.repeat(np.cumsum(span) - span, span)
    face = tid[rid]
    rows = row[rid]
    x = col + 0.5 - c[face, 0]
    y = rows + 0.5 - c[face, 1]
    l0 = m0[face, 0] * x + m0[face, 1] * y
    l1 = m1[face, 0] * x + m1[face, 1] * y
    bary = np.stack([l0, l1, 1.0 - l0 - l1], axis=1)
    return TexelHits(int(size), rows * size + col, face, bary)


def texel_samples(uvs: np.ndarray, uv_faces: np.ndarray, size: int) -> TexelHits:
    """One hit per covered texel (`rasterize_uv`, duplicates on shared edges removed), ascending.

    Args:
        uvs: (T, 2) float UVs in [0, 1], origin bottom-left.
        uv_faces: (F, 3) int UV index per face corner.
        size: texture width = height, pixels.

    Returns:
        `TexelHits` with unique ``pixel``; barycentrics clipped to the triangle and renormalised.
    """
    hits = rasterize_uv(uvs, uv_faces, size)
    k = hits.pixel.shape[0]
    first_hit = np.full(int(size) * int(size), k, dtype=np.int64)
    np.minimum.at(first_hit, hits.pixel, np.arange(k, dtype=np.int64))  # the first hit of every texel
    pixel = np.nonzero(first_hit < k)[0]
    first = first_hit[pixel]
    bary = np.clip(hits.bary[first], 0.0, None)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-30)
    return TexelHits(hits.size, pixel, hits.face[first], bary)


def bake_vertex_colors(
    uvs: np.ndarray, uv_faces: np.ndarray, faces: np.ndarray, colors: np.ndarray, size: int
) -> np.ndarray:
    """Per-vertex values rasterised into a UV texture, every uncovered texel filled from the nearest chart.

    Args:
        uvs: (T, 2) float UVs in [0, 1], origin bottom-left.
        uv_faces: (F, 3) int UV index per face corner.
        faces: (F, 3) int the mesh's triangles (which vertex each corner is).
        colors: (V, C) float per-vertex values.
        size: texture width = height, pixels.

    Returns:
        (size, size, C) float32 image, row 0 at the top.
    """
    values = np.asarray(colors, dtype=np.float64)
    hits = texel_samples(uvs, uv_faces, size)
    image = np.zeros((size * size, values.shape[1]), dtype=np.float32)
    image[hits.pixel] = interpolate(values, faces, hits.face, hits.bary)
    covered = np.zeros(size * size, dtype=bool)
    covered[hits.pixel] = True
    image = image.reshape(size, size, -1)
    if not covered.any():
        return image
    return dilate(image, covered.reshape(size, size), 2 * size, values.mean(axis=0))


# ---------------------------------------------------------------------------- surface projection


class SurfaceLocator:
    """Nearest-point queries on a triangle mesh (the full-resolution source).

    Attributes:
        points: (V, 3) float64 vertices.
        faces: (F, 3) int64 triangles.
        plane: (F, 2, 3) float32 rows mapping ``q − a`` to the barycentric (v, w) of the
            projection of ``q`` into face ``(a, b, c)``'s plane.
        tree: libigl's axis-aligned bounding-box tree over the faces (exact closest points),
            built on first use (a surface split into groups queries only its groups' trees).
    """

    def __init__(self, points: np.ndarray, faces: np.ndarray, plane: np.ndarray) -> None:
        self.points = points
        self.faces = faces
        self.plane = plane
        self._tree: igl.AABB | None = None

    @property
    def tree(self) -> igl.AABB:
        if self._tree is None:
            self._tree = igl.AABB()
            if len(self.faces):
                self._tree.init(self.points, self.faces)
        return self._tree


def surface_locator(points: np.ndarray, faces: np.ndarray) -> SurfaceLocator:
    """Precompute a `SurfaceLocator` (one tree, shared by every query on the mesh).

    Args:
        points: (V, 3) float vertices, any frame.
        faces: (F, 3) int triangles.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    e1 = p[f[:, 1]] - p[f[:, 0]]
    e2 = p[f[:, 2]] - p[f[:, 0]]
    g11 = np.einsum("ij,ij->i", e1, e1)
    g12 = np.einsum("ij,ij->i", e1, e2)
    g22 = np.einsum("ij,ij->i", e2, e2)
    det = g11 * g22 - g12 * g12
    inv = np.where(np.abs(det) > 1e-30, 1.0 / np.where(np.abs(det) > 1e-30, det, 1.0), 0.0)
    # (v, w) = G⁻¹ [e1·d, e2·d]: rows of G⁻¹ [e1; e2]
    row_v = (g22 * inv)[:, None] * e1 - (g12 * inv)[:, None] * e2
    row_w = (g11 * inv)[:, None] * e2 - (g12 * inv)[:, None] * e1
    plane = np.stack([row_v, row_w], axis=1).astype(np.float32)
    return SurfaceLocator(p, f, plane)


def sub_locator(locator: SurfaceLocator, face_ids: np.ndarray) -> SurfaceLocator:
    """The locator of some of a mesh's faces (same vertices; the per-face planes are the mesh's)."""
    ids = np.asarray(face_ids, dtype=np.int64)
    return SurfaceLocator(locator.points, np.ascontiguousarray(locator.faces[ids]), locator.plane[ids])


@dataclass
class SurfaceHits:
    """Points located on a mesh.

    Attributes:
        points: (K, 3) float64 positions on the mesh.
        face: (K,) int64 face containing each.
        bary: (K, 3) float64 barycentric coordinates in that face (non-negative, sum 1).
    """

    points: np.ndarray
    face: np.ndarray
    bary: np.ndarray


def locate(locator: SurfaceLocator, query: np.ndarray, chunk: int = 500_000) -> SurfaceHits:
    """Project points to the mesh: the closest point of every query (libigl's AABB tree, exact).

    Args:
        locator: the mesh (`surface_locator`).
        query: (K, 3) float points, the mesh's frame.
        chunk: queries per batch (memory).

    Returns:
        `SurfaceHits`; the barycentrics are those of the closest point in its face.
    """
    q_all = np.asarray(query, dtype=np.float64)
    n = q_all.shape[0]
    out_f = np.zeros(n, dtype=np.int64)
    close = np.empty((n, 3), dtype=np.float64)
    if n and len(locator.faces):
        for s in range(0, n, chunk):
            q = np.ascontiguousarray(q_all[s : s + chunk])
            _, face, point = locator.tree.squared_distance(locator.points, locator.faces, q)
            out_f[s : s + q.shape[0]] = np.asarray(face, dtype=np.int64).reshape(-1)
            close[s : s + q.shape[0]] = point
    bary = np.clip(_barycentric(locator, close, out_f), 0.0, None)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-30)
    tri = locator.points[locator.faces[out_f]]
    return SurfaceHits(np.einsum("nk,nkd->nd", bary, tri), out_f, bary)


@dataclass(frozen=True)
class GroupLocators:
    """The source surface split into groups that texels may only project within (eyeballs apart).

    Attributes:
        source_group: (F_src,) int64 group of each source face.
        locators: group → (its `SurfaceLocator`, (F_g,) int64 the source face ids it holds).
    """

    source_group: np.ndarray
    locators: dict[int, tuple[SurfaceLocator, np.ndarray]]


def group_locators(locator: SurfaceLocator, source_group: np.ndarray) -> GroupLocators:
    """One locator per group of source faces (built once per surface, shared by every LOD)."""
    group = np.asarray(source_group, dtype=np.int64)
    out = {}
    for g in np.unique(group):
        ids = np.nonzero(group == g)[0]
        out[int(g)] = (sub_locator(locator, ids), ids)
    return GroupLocators(group, out)


def locate_in_groups(
    locator: SurfaceLocator, groups: GroupLocators, query: np.ndarray, query_group: np.ndarray
) -> SurfaceHits:
    """`locate`, each query only onto the source faces of its own group (global face ids returned).

    A query whose group has no source faces is located on the whole surface.
    """
    q = np.asarray(query, dtype=np.float64)
    qg = np.asarray(query_group, dtype=np.int64)
    points, face, bary = np.zeros_like(q), np.zeros(q.shape[0], np.int64), np.zeros_like(q)
    for g in np.unique(qg):
        sel = np.nonzero(qg == g)[0]
        sub, ids = groups.locators.get(int(g), (locator, np.arange(len(locator.faces))))
        hits = locate(sub, q[sel])
        points[sel], face[sel], bary[sel] = hits.points, ids[hits.face], hits.bary
    return SurfaceHits(points, face, bary)


def _barycentric(locator: SurfaceLocator, q: np.ndarray, face: np.ndarray) -> np.ndarray:
    """(K, 3) float64 barycentrics of the projections of ``q`` into the planes of ``face``."""
    d = q - locator.points[locator.faces[face, 0]]
    rows = locator.plane[face].astype(np.float64)
    v = np.einsum("nj,nj->n", rows[:, 0], d)
    w = np.einsum("nj,nj->n", rows[:, 1], d)
    return np.stack([1.0 - v - w, v, w], axis=1)


def interpolate(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex values.

    Args:
        values: (V, C) float per-vertex values.
        faces: (F, 3) int triangles.
        face: (K,) int face per sample.
        bary: (K, 3) float barycentric coordinates.

    Returns:
        (K, C) float64.
    """
    v = np.asarray(values, dtype=np.float64)
    corners = np.asarray(faces, dtype=np.int64)[np.asarray(face, dtype=np.int64)]
    return np.einsum("nk,nkc->nc", np.asarray(bary, dtype=np.float64), v[corners])


def read_field(field: Field | np.ndarray, locator: SurfaceLocator, hits: SurfaceHits) -> np.ndarray:
    """A field at located points.

    Args:
        field: a callable ``(K, 3) float32 points → (K, C)``, evaluated at ``hits.points``, or
            (V_src, C) per-vertex values of the located mesh, interpolated barycentrically.
        locator: the mesh the hits lie on.
        hits: the located points.

    Returns:
        (K, C) float64.
    """
    if callable(field):
        out = np.asarray(field(hits.points.astype(np.float32)), dtype=np.float64)
        return out.reshape(hits.points.shape[0], -1)
    values = np.asarray(field, dtype=np.float64)
    if values.shape[0] != locator.points.shape[0]:
        raise ValueError(f"per-vertex field has {values.shape[0]} rows for {locator.points.shape[0]} vertices")
    return interpolate(values.reshape(values.shape[0], -1), locator.faces, hits.face, hits.bary)


# ------------------------------------------------------------------------------ face lattices


@dataclass
class FaceLattice:
    """A triangular lattice of sample points on every face of a mesh.

    Face ``f`` with ``n = n[f]`` subdivisions carries the points of barycentrics
    ``((n − i − j)/n, i/n, j/n)`` for ``i + j ≤ n``, stored from ``offset[f]`` with ``i`` outer.

    Attributes:
        n: (F,) int64 subdivisions per face (≥ 1).
        offset: (F,) int64 first sample of each face.
        points: (S, 3) float64 sample positions.
        face: (S,) int64 face of each sample.
        bary: (S, 3) float64 barycentric coordinates of each sample in its face.
    """

    n: np.ndarray
    offset: np.ndarray
    points: np.ndarray
    face: np.ndarray
    bary: np.ndarray


def face_lattice(points: np.ndarray, faces: np.ndarray, spacing: np.ndarray | float) -> FaceLattice:
    """Lattice points on every face, about ``spacing`` apart.

    Args:
        points: (V, 3) float vertices.
        faces: (F, 3) int triangles.
        spacing: scalar or (F,) float target sample distance per face (the vertices' units).

    Returns:
        `FaceLattice` with ``n = clip(round(longest edge / spacing), 1, MAX_LATTICE)``.
    """
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = p[f]
    edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    h = np.broadcast_to(np.asarray(spacing, dtype=np.float64), edge.shape)
    n = np.clip(np.round(edge / np.maximum(h, 1e-30)), 1, MAX_LATTICE).astype(np.int64)
    count = (n + 1) * (n + 2) // 2
    offset = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    total = int(count.sum())
    out = np.empty((total, 3))
    out_face = np.empty(total, dtype=np.int64)
    out_bary = np.empty((total, 3))
    for m in np.unique(n):
        ids = np.nonzero(n == m)[0]
        i, j = np.array([(a, b) for a in range(m + 1) for b in range(m + 1 - a)], dtype=np.float64).T
        bary = np.stack([(m - i - j) / m, i / m, j / m], axis=1)  # (M, 3)
        slots = (offset[ids][:, None] + np.arange(bary.shape[0])[None, :]).reshape(-1)
        out[slots] = np.einsum("mk,fkd->fmd", bary, tri[ids]).reshape(-1, 3)
        out_face[slots] = np.repeat(ids, bary.shape[0])
        out_bary[slots] = np.tile(bary, (ids.shape[0], 1))
    return FaceLattice(n, offset, out, out_face, out_bary)


def lattice_interpolate(lattice: FaceLattice, values: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Values at points of the faces, linear within the lattice cell containing each point.

    Args:
        lattice: the lattice the values live on.
        values: (S, C) float values per lattice point.
        face: (K,) int face per query.
        bary: (K, 3) float barycentrics in that face (non-negative, sum 1).

    Returns:
        (K, C) float64 (accumulated in float32).
    """
    fc = np.asarray(face, dtype=np.int64)
    br = np.asarray(bary, dtype=np.float64)
    vals = np.asarray(values, dtype=np.float32)
    out = np.empty((fc.shape[0], vals.shape[1]), dtype=np.float64)
    for s in range(0, fc.shape[0], _BLOCK):  # blocks whose temporaries stay in the cache
        out[s : s + _BLOCK] = _lattice_block(lattice, vals, fc[s : s + _BLOCK], br[s : s + _BLOCK])
    return out


_BLOCK = 16_384  # texels per block of per-texel arithmetic


def _lattice_block(lattice: FaceLattice, vals: np.ndarray, fc: np.ndarray, br: np.ndarray) -> np.ndarray:
    n = lattice.n[fc]
    scale = n * (1.0 - 1e-9)  # keeps i + j ≤ n − 1 on the far edge
    ip, jp = br[:, 1] * scale, br[:, 2] * scale
    i, j = ip.astype(np.int64), jp.astype(np.int64)
    u, v = ip - i, jp - j
    lower = u + v <= 1.0
    base = lattice.offset[fc] + i * (n + 1) - (i * (i - 1)) // 2 + j  # flat index of (i, j)
    right = base + (n + 1 - i)  # (i + 1, j)
    # lower cell: (i, j), (i + 1, j), (i, j + 1); upper cell: (i + 1, j + 1), (i + 1, j), (i, j + 1)
    c0 = np.where(lower, base, right + 1)
    w0 = np.where(lower, 1.0 - u - v, u + v - 1.0).astype(np.float32)[:, None]
    w1 = np.where(lower, u, 1.0 - v).astype(np.float32)[:, None]
    w2 = np.where(lower, v, 1.0 - u).astype(np.float32)[:, None]
    out = w0 * vals[c0]
    out += w1 * vals[right]
    out += w2 * vals[base + 1]
    return out


# ------------------------------------------------------------------------------ tangent space


@dataclass
class TangentFrames:
    """Per face corner shading frames of a LOD (the glTF exporter's vertices).

    Attributes:
        normals: (F, 3, 3) float64 unit vertex normals at the corners.
        tangents: (F, 3, 4) float64 MikkTSpace-style tangents xyz and handedness w.
    """

    normals: np.ndarray
    tangents: np.ndarray


def tangent_frames(
    points: np.ndarray, faces: np.ndarray, normals: np.ndarray, uvs: np.ndarray, uv_faces: np.ndarray
) -> TangentFrames:
    """Corner normals and tangents exactly as `exporters.gltf` writes them.

    Args:
        points: (V, 3) float vertices (the asset's points; any frame with the same orientation).
        faces: (F, 3) int triangles.
        normals: (V, 3) float vertex normals (renormalised here).
        uvs: (T, 2) float UVs, origin bottom-left.
        uv_faces: (F, 3) int UV index per face corner.
    """
    split = split_seams(faces, uv_faces, len(uvs))
    n = np.asarray(normals, dtype=np.float64)[split.source]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    n32 = n.astype(np.float32)
    tangents = vertex_tangents(
        np.asarray(points, dtype=np.float32)[split.source],
        n32,
        np.asarray(uvs, np.float64)[split.uv_index],
        split.faces,
    )
    return TangentFrames(n[split.faces], tangents.astype(np.float64)[split.faces])


def encode_tangent_normals(detail: np.ndarray, normal: np.ndarray, tangent: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """Detail normals in tangent space, as [0, 1] RGB (OpenGL: +Y along the bitangent).

    The inverse of the decoder ``normalize(x·T + y·B + z·N)`` with ``B = sign · cross(N, T)``.

    Args:
        detail: (K, 3) float target normals (unit or not), same frame as ``normal``.
        normal: (K, 3) float interpolated surface normals.
        tangent: (K, 3) float interpolated tangents.
        sign: (K,) float handedness (±1).

    Returns:
        (K, 3) float64 in [0, 1]; ``(0.5, 0.5, 1)`` where ``detail`` is along ``normal``.
    """
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    t = np.asarray(tangent, dtype=np.float64)
    t = t - n * np.einsum("ij,ij->i", t, n)[:, None]  # the decoder's T is orthogonal to N up to interpolation
    t = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    s = np.where(np.asarray(sign, dtype=np.float64) < 0.0, -1.0, 1.0)
    b = s[:, None] * np.cross(n, t)
    d = np.asarray(detail, dtype=np.float64)
    ts = np.stack([np.einsum("ij,ij->i", d, t), np.einsum("ij,ij->i", d, b), np.einsum("ij,ij->i", d, n)], axis=1)
    length = np.linalg.norm(ts, axis=1, keepdims=True)
    ts = np.where(length > 1e-12, ts / np.maximum(length, 1e-30), np.array([0.0, 0.0, 1.0]))
    return np.clip(0.5 * ts + 0.5, 0.0, 1.0)


# ------------------------------------------------------------------------------------- images


def dilation_source(covered: np.ndarray, padding: int) -> tuple[np.ndarray, np.ndarray]:
    """Where chart dilation reads from: the nearest covered texel within ``padding``.

    Args:
        covered: (S, S) bool texels written by the bake.
        padding: dilation radius, texels (Euclidean).

    Returns:
        (S, S) bool texels to write (covered or within ``padding``) and (2, S, S) int64 the
        (row, col) each of them copies.
    """
    if not covered.any():
        return np.zeros_like(covered), np.zeros((2, *covered.shape), dtype=np.int64)
    dist, index = ndimage.distance_transform_edt(~covered, return_indices=True)
    return dist <= padding, index


def dilate(
    image: np.ndarray,
    covered: np.ndarray,
    padding: int,
    fill: np.ndarray | tuple[float, ...],
    source: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Extend charts by ``padding`` texels (nearest covered texel), fill the rest with ``fill``.

    Args:
        image: (S, S, C) float image (uncovered texels ignored).
        covered: (S, S) bool texels written by the bake.
        padding: dilation radius, texels (Euclidean).
        fill: (C,) value for texels farther than ``padding`` from every chart.
        source: `dilation_source` of ``covered`` when already computed (several maps).

    Returns:
        (S, S, C) float32.
    """
    img = np.asarray(image, dtype=np.float32)
    near, (iy, ix) = dilation_source(covered, padding) if source is None else source
    out = img.reshape(-1, img.shape[-1]).copy()
    grown = np.nonzero((near & ~covered).reshape(-1))[0]  # covered texels are their own source
    out[grown] = out[iy.reshape(-1)[grown] * img.shape[1] + ix.reshape(-1)[grown]]
    out[~near.reshape(-1)] = np.asarray(fill, dtype=np.float32)
    return out.reshape(img.shape)


@dataclass
class BakedMaps:
    """The baked textures of one LOD.

    Attributes:
        albedo: (S, S, 3) float32 in [0, 1], the colour field's values (sRGB-encoded when the
            field is), row 0 at the top.
        normal: (S, S, 3) float32 in [0, 1], tangent-space, OpenGL +Y.
        covered: (S, S) bool texels inside a chart.
        n_samples: points located on the source (texels, or lattice points).
        max_distance: largest distance from a sample's LOD point to its source point (the
            frame's units): how far the LOD strays from the source.
    """

    albedo: np.ndarray
    normal: np.ndarray
    covered: np.ndarray
    n_samples: int
    max_distance: float


def _texel_edge(points: np.ndarray, faces: np.ndarray, uvs: np.ndarray, uv_faces: np.ndarray, size: int) -> np.ndarray:
    """(F,) float64 edge length of one texel on each face, in the points' units."""
    tri = np.asarray(points, dtype=np.float64)[faces]
    area3 = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    t = np.asarray(uvs, dtype=np.float64)[uv_faces] * size
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    area_px = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    return np.sqrt(area3 / np.maximum(area_px, 1e-12))


def bake_maps(
    points: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray,
    uvs: np.ndarray,
    uv_faces: np.ndarray,
    size: int,
    locator: SurfaceLocator,
    color: Field | np.ndarray,
    normal: Field | np.ndarray,
    *,
    padding: int = BAKE_PADDING,
    tangent_points: np.ndarray | None = None,
    sample_spacing: float | None = None,
    groups: tuple[GroupLocators, np.ndarray] | None = None,
) -> BakedMaps:
    """Bake albedo and a tangent-space normal map for one LOD.

    Args:
        points: (V, 3) float LOD vertices, the source's frame (what texels project from).
        faces: (F, 3) int LOD triangles.
        normals: (V, 3) float LOD vertex normals the normal map is relative to (the asset's).
        uvs: (T, 2) float UVs in [0, 1], origin bottom-left.
        uv_faces: (F, 3) int UV index per face corner.
        size: texture width = height, pixels.
        locator: the full-resolution source surface (`surface_locator`).
        color: colour field, callable ``(K, 3) points → (K, 3)`` in [0, 1] or (V_src, 3) values.
        normal: detail-normal field, callable ``(K, 3) points → (K, 3)`` or (V_src, 3) values,
            same orientation as ``normals``.
        padding: chart dilation, texels.
        tangent_points: (V, 3) float points the tangents are computed from (the asset's points,
            e.g. in metres); None = ``points``.
        sample_spacing: None projects every texel to the source; a distance (the points' units,
            e.g. the source's grid spacing) projects a lattice on each LOD face instead, about
            ``max(sample_spacing, texel size)`` apart, and interpolates the albedo and the
            encoded tangent-space normals to the texels: the same detail when texels are finer
            than the source, at a fraction of the cost. Where that lattice would have as many
            points as the LOD has texels (small textures), the texels are projected instead.
        groups: (`group_locators` of the source, (F,) int group of each LOD face): texels then
            project only onto source faces of their own face's group, so an eyeball's texels
            never read the lids around it. None: onto the whole source.

    Returns:
        `BakedMaps`.
    """
    pts = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    uv_f = np.asarray(uv_faces, dtype=np.int64)
    samples = texel_samples(uvs, uv_f, size)
    frames = tangent_frames(pts if tangent_points is None else tangent_points, f, normals, uvs, uv_f)
    lattice = None
    if sample_spacing is not None:  # a lattice on each face, interpolated to the texels afterwards
        spacing = np.maximum(float(sample_spacing), _texel_edge(pts, f, uvs, uv_f, size))
        lattice = face_lattice(pts, f, spacing)
        if lattice.face.shape[0] >= samples.face.shape[0]:  # no cheaper than the texels themselves
            lattice = None
    if lattice is None:  # every texel projected and encoded
        at_face, at_bary = samples.face, samples.bary
    else:
        at_face, at_bary = lattice.face, lattice.bary
    on_lod = np.einsum("nk,nkd->nd", at_bary, pts[f[at_face]])
    if groups is None:
        hits = locate(locator, on_lod)
    else:
        hits = locate_in_groups(locator, groups[0], on_lod, np.asarray(groups[1], np.int64)[at_face])
    albedo_vals = np.clip(read_field(color, locator, hits)[:, :3], 0.0, 1.0)
    detail = read_field(normal, locator, hits)[:, :3]
    n_interp = np.einsum("nk,nkd->nd", at_bary, frames.normals[at_face])
    t_all = frames.tangents[at_face]
    t_interp = np.einsum("nk,nkd->nd", at_bary, t_all[:, :, :3])
    sign = np.einsum("nk,nk->n", at_bary, t_all[:, :, 3])
    encoded = encode_tangent_normals(detail, n_interp, t_interp, sign)
    n_samples = int(on_lod.shape[0])
    dist = np.linalg.norm(hits.points - on_lod, axis=1)
    if lattice is not None:
        inside = lattice_interpolate(
            lattice, np.concatenate([albedo_vals, encoded], axis=1), samples.face, samples.bary
        )
        albedo_vals, encoded = inside[:, :3], inside[:, 3:]
    n_px = size * size
    albedo = np.zeros((n_px, 3), np.float32)
    normal_img = np.zeros((n_px, 3), np.float32)
    albedo[samples.pixel] = albedo_vals
    normal_img[samples.pixel] = encoded
    covered = samples.mask()
    source = dilation_source(covered, padding)
    fill = albedo_vals.mean(axis=0) if albedo_vals.shape[0] else np.full(3, 0.5)
    return BakedMaps(
        albedo=dilate(albedo.reshape(size, size, 3), covered, padding, fill, source),
        normal=dilate(normal_img.reshape(size, size, 3), covered, padding, FLAT_NORMAL, source),
        covered=covered,
        n_samples=n_samples,
        max_distance=float(dist.max()) if dist.size else 0.0,
    )
