"""Inside/outside labels for scan meshes by the generalized winding number (libigl).

A point is inside when its generalized winding number w with respect to the triangle mesh is
above 0.5 (`WINDING_THRESHOLD`). Unlike ray parity, the winding number stays meaningful for
meshes with holes (an open neck), overlapping or self-intersecting parts (a hair shell pushed
through the scalp) and inconsistent components: w is 1 inside a closed surface, 0 outside and
≈ the covered solid angle / 4π next to a hole (docs/data.md §4).

Evaluation uses libigl's Barnes-Hut fast winding number over a cached BVH
(``igl.FastWindingNumberBVH``), queried in chunks so memory stays bounded for any point count.

Measured (2-core VM, icosphere with 81,920 faces, 200k points half uniform in the padded box,
half near the surface, best of 2): BVH build 0.05 s + chunked queries 0.35-0.39 s, against 0.63-0.67 s
for a one-shot ``igl.fast_winding_number(V, F, Q)`` (identical values) and 4.7 s for the exact
``igl.winding_number`` (identical labels). The exact hierarchical evaluation is the only
watertight-specific method installed here, and it is ~10x slower. Ray parity without embree runs at
~70 points/s, so this module has no separate watertight fast path: none that is installed is faster.

All functions take vertices in any consistent frame and units; the labels do not depend on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WINDING_THRESHOLD = 0.5
DEFAULT_CHUNK = 262_144
# An inside test is "clear" at a point when w is within this distance of an integer.
CLEAR_TOLERANCE = 0.15
# Fraction of near-surface probe pairs that must be clear for a mesh's inside to count as decided.
MIN_CLEAR_FRACTION = 0.75
# A mesh whose thinnest bbox side is below this fraction of its longest side is a flat sheet.
MIN_THICKNESS_RATIO = 1e-3


def _as_mesh_arrays(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"faces: expected shape (F, 3) with F > 0, got {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces: vertex index out of range 0..{len(v) - 1}")
    return v, f


class WindingNumber:
    """Generalized winding number of one triangle mesh, with the BVH built once.

    Args:
        vertices: (V, 3) float vertex positions.
        faces: (F, 3) int triangles (any orientation convention; outward-wound gives w = +1 inside).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import igl

        self.vertices, self.faces = _as_mesh_arrays(vertices, faces)
        self._bvh = igl.FastWindingNumberBVH()
        self._bvh.init(self.vertices, self.faces)

    def __call__(self, points: np.ndarray, chunk_size: int = DEFAULT_CHUNK) -> np.ndarray:
        """Winding numbers at query points.

        Args:
            points: (N, 3) float query points, same frame as the mesh.
            chunk_size: points per BVH query (bounds temporary memory).

        Returns:
            (N,) float64 winding numbers.
        """
        q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(q), dtype=np.float64)
        step = max(1, int(chunk_size))
        for start in range(0, len(q), step):
            out[start : start + step] = self._bvh.winding_number(q[start : start + step])
        return out

    def inside(self, points: np.ndarray, chunk_size: int = DEFAULT_CHUNK) -> np.ndarray:
        """(N,) bool: winding number > `WINDING_THRESHOLD` at each of the (N, 3) points."""
        return self(points, chunk_size) > WINDING_THRESHOLD


def winding_numbers(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, chunk_size: int = DEFAULT_CHUNK
) -> np.ndarray:
    """Generalized winding numbers of (N, 3) points w.r.t. the mesh (V, 3) / (F, 3); returns (N,) float64."""
    return WindingNumber(vertices, faces)(points, chunk_size)


def inside_labels(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, chunk_size: int = DEFAULT_CHUNK
) -> np.ndarray:
    """Occupancy of (N, 3) points w.r.t. the mesh (V, 3) / (F, 3): (N,) bool, True where w > 0.5."""
    return WindingNumber(vertices, faces).inside(points, chunk_size)


def face_areas_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-face areas (F,) float64 and unit normals (F, 3) float64 (zero for degenerate faces)."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, double_area[:, None], out=np.zeros_like(cross), where=double_area[:, None] > 0)
    return 0.5 * double_area, normals


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-uniform random points on a triangle mesh.

    Args:
        vertices: (V, 3) float vertex positions.
        faces: (F, 3) int triangles with a positive total area.
        count: number of points.
        rng: the random generator (the result is a pure function of its state).

    Returns:
        points (count, 3) float64, face_index (count,) int64, barycentric (count, 3) float64 weights of
        the face's three corners.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    areas, _ = face_areas_normals(v, f)
    total = areas.sum()
    if not total > 0:
        raise ValueError("faces: total surface area is zero")
    cdf = np.cumsum(areas / total)
    cdf[-1] = 1.0
    face_index = np.minimum(np.searchsorted(cdf, rng.random(count), side="right"), len(f) - 1)
    r1 = np.sqrt(rng.random(count))
    r2 = rng.random(count)
    bary = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)
    points = np.einsum("nk,nkc->nc", bary, v[f[face_index]])
    return points, face_index.astype(np.int64), bary


@dataclass(frozen=True)
class InsideCheck:
    """Whether a mesh's inside can be decided by its winding number.

    Attributes:
        decidable: True when the labels mean something (see `check_inside`).
        inverted: True when the faces are wound inwards (w ≈ −1 inside); flip them before labelling.
        clear_fraction: fraction of near-surface probe pairs whose w is within `CLEAR_TOLERANCE` of an
            integer on both sides and changes by one across the surface.
        corner_winding: largest |w| at the 8 corners of the padded bbox (should be ≈ 0).
        reason: what is wrong, empty when decidable.
    """

    decidable: bool
    inverted: bool
    clear_fraction: float
    corner_winding: float
    reason: str = ""


def check_inside(
    vertices: np.ndarray, faces: np.ndarray, samples: int = 256, seed: int = 0, winding: WindingNumber | None = None
) -> InsideCheck:
    """Decide whether the winding-number inside test is meaningful for this mesh.

    Probes: ``samples`` area-uniform surface points p with unit face normals n; w is evaluated at
    p − εn and p + εn (ε = 0.1 % of the bbox diagonal) and at the 8 corners of the bbox padded by
    10 % of its diagonal. A solid (closed, or open by a neck-sized hole) gives w ≈ 1 / 0 on the two
    sides and 0 at the corners. A flat sheet gives ±0.5, a face-only mask or a mesh missing a large
    part gives values far from integers, and inward-wound faces give −1 / 0 (reported as
    ``inverted``; still decidable after flipping the faces).

    Thresholds (measured on spheres cut open by growing caps, 256 probes): openings up to 0.92 of
    the radius pass (clear fraction ≥ 0.85; a neck hole is far smaller), as do a cylinder without its
    bottom cap (0.81) and overlapping closed parts (1.0); an opening of 0.98 of the radius (0.61), a
    hemisphere, an open tube, a plane (0) and a sphere missing 40 % of its faces (0.36) fail.

    Args:
        vertices: (V, 3) float vertex positions.
        faces: (F, 3) int triangles.
        samples: number of probe pairs.
        seed: seed of the probe positions (the check is deterministic).
        winding: an already built `WindingNumber` of this mesh, to reuse its BVH.

    Returns:
        The `InsideCheck`.
    """
    v, f = _as_mesh_arrays(vertices, faces)
    used = v[np.unique(f)]
    lo, hi = used.min(axis=0), used.max(axis=0)
    extent = hi - lo
    if not extent.max() > 0:
        return InsideCheck(False, False, 0.0, 0.0, "all faces collapse to one point")
    thinness = float(extent.min() / extent.max())
    if thinness < MIN_THICKNESS_RATIO:
        return InsideCheck(
            False, False, 0.0, 0.0, f"a flat sheet (thinnest bbox side {thinness:.1e} of the longest); it has no inside"
        )
    areas, normals = face_areas_normals(v, f)
    if not areas.sum() > 0:
        return InsideCheck(False, False, 0.0, 0.0, "every face has zero area")
    rng = np.random.default_rng(seed)
    points, face_index, _ = sample_surface(v, f, samples, rng)
    n = normals[face_index]
    diag = float(np.linalg.norm(extent))
    eps = 1e-3 * diag
    pad = 0.1 * diag
    corners = np.array([[x, y, z] for x in (lo[0] - pad, hi[0] + pad) for y in (lo[1] - pad, hi[1] + pad)
                        for z in (lo[2] - pad, hi[2] + pad)])  # fmt: skip
    wn = winding if winding is not None else WindingNumber(v, f)
    w = wn(np.concatenate([points - eps * n, points + eps * n, corners]))
    w_in, w_out, w_corner = w[:samples], w[samples : 2 * samples], w[2 * samples :]
    corner = float(np.abs(w_corner).max())
    orientation = float(np.mean(w_in + w_out))
    inverted = orientation < 0
    if inverted:
        w_in, w_out = -w_out, -w_in  # the same probes seen with the faces flipped
    near_int = (np.abs(w_in - np.round(w_in)) < CLEAR_TOLERANCE) & (np.abs(w_out - np.round(w_out)) < CLEAR_TOLERANCE)
    clear = near_int & (np.round(w_in) - np.round(w_out) == 1) & (np.round(w_out) >= 0)
    fraction = float(clear.mean())
    if corner > CLEAR_TOLERANCE:
        reason = f"winding number {corner:.2f} at a bbox corner, expected 0 (outside)"
        return InsideCheck(False, inverted, fraction, corner, reason)
    if abs(orientation) < 0.25 or fraction < MIN_CLEAR_FRACTION:
        reason = (
            f"inside cannot be decided: only {fraction:.0%} of near-surface probes get a clear inside/outside "
            f"winding number (need {MIN_CLEAR_FRACTION:.0%}); an open sheet, a face-only mask or a mesh "
            "missing large parts"
        )
        return InsideCheck(False, inverted, fraction, corner, reason)
    return InsideCheck(True, inverted, fraction, corner, "")
