"""Signed distance fields of a synthetic bust: posed head mesh, analytic eyes, neck and shoulders.

Convention everywhere: **negative inside**, metres, the head model's frame (Y up, face towards +Z,
subject's left +X) unless a function says otherwise.

- `MeshSDF`: exact unsigned distance to a triangle mesh (libigl's AABB tree,
  ``igl.point_mesh_squared_distance``) with the sign of the generalized winding number
  (``igl.fast_winding_number`` > 0.5 is inside), which is robust to the self-intersections a posed
  LBS mesh can have. The head mesh's open neck is closed with a fan first.
- analytic primitives (`sdf_sphere`, `sdf_ellipsoid`, `sdf_capsule`) and the polynomial
  `smooth_min` / `smooth_max` (their gradients are convex combinations, so unions of distance
  fields stay 1-Lipschitz and the narrow band below remains valid).
- `BodySDF`: neck stem, shoulder capsules and chest ellipsoid in the root joint's frame, cut flat.
- `BustSDF`: the union of head, eyes, body and hair, with per-component values for colouring.
- `evaluate_narrow_band`: coarse-to-fine evaluation on a lattice (stride 4 → 2 → 1): only cells
  whose corners come within about a cell diagonal of the surface are refined, the rest is
  trilinearly interpolated (their sign is certain, so marching cubes sees the same surface).

Measured on the shared 2-core VM (head mesh 8.8k faces, 128 voxels along the bust's ~0.45 m
side, a lattice of ~1.6 M points): 0.3-0.47 M points are evaluated, 1.0-2.5 s per scan; libigl's
exact distance takes 0.37 s and its fast winding number 0.2 s per 200k points. The band values
equal a full evaluation exactly near the surface (tests/data/test_synth.py), and marching-cubes
vertices lie 0.03 mm (mean) from the posed head mesh.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import igl
import numpy as np

from pipeline.data.synth.params import BodyParams
from pipeline.geometry.topology import close_boundary_loops  # noqa: F401  (re-exported for the synth)

SdfFn = Callable[[np.ndarray], np.ndarray]


# ------------------------------------------------------------------------------------------ primitives


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum (a blend of width ``k`` metres; ``k <= 0`` is the plain minimum)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1.0 - h) + a * h - k * h * (1.0 - h)


def smooth_max(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth maximum, ``-smooth_min(-a, -b, k)``."""
    return -smooth_min(-a, -b, k)


def sdf_sphere(points: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """(N,) exact distance to a sphere. points (N, 3), centre (3,), metres."""
    return np.linalg.norm(points - centre, axis=1) - radius


def sdf_ellipsoid(points: np.ndarray, centre: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N,) distance bound to an axis-aligned ellipsoid (exact on the surface, good near it).

    Uses the gradient-normalised implicit ``k0 (k0 - 1) / k1`` with ``k0 = |p / r|`` and
    ``k1 = |p / r²|``.
    """
    q = (points - centre) / radii
    k0 = np.linalg.norm(q, axis=1)
    k1 = np.linalg.norm(q / radii, axis=1)
    return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)


def sdf_capsule(points: np.ndarray, a: np.ndarray, b: np.ndarray, radius_a: float, radius_b: float) -> np.ndarray:
    """(N,) distance (bound) to a capsule from ``a`` to ``b`` whose radius tapers linearly."""
    ab = b - a
    t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.linalg.norm(points - closest, axis=1) - (radius_a + (radius_b - radius_a) * t)


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) column-vector transform to (N, 3) points."""
    return points @ matrix[:3, :3].T + matrix[:3, 3]


# ------------------------------------------------------------------------------------------ the head mesh


class MeshSDF:
    """Signed distance to a triangle mesh: exact distance, generalized-winding-number sign.

    Args:
        vertices: (V, 3) float positions, metres.
        faces: (F, 3) int triangles; holes and self-intersections are tolerated.
        margin: points farther than this outside the mesh's bounding box get the (positive,
            smaller) distance to the box instead of an exact value, which is enough for unions
            whose other parts decide the surface there.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, margin: float = 0.08) -> None:
        self.vertices = np.ascontiguousarray(vertices, np.float64)
        self.faces = np.ascontiguousarray(faces, np.int64)
        self.lo = self.vertices.min(axis=0)
        self.hi = self.vertices.max(axis=0)
        self.margin = float(margin)

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest surface points: (distance (N,), face index (N,) int64, point (N, 3))."""
        pts = np.ascontiguousarray(points, np.float64)
        if len(pts) == 0:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        sq, face, closest = igl.point_mesh_squared_distance(pts, self.vertices, self.faces)
        return np.sqrt(sq), face, closest

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N,) float32 signed distance at (N, 3) points, negative inside."""
        pts = np.ascontiguousarray(points, np.float64)
        outside = np.maximum(np.maximum(self.lo - pts, pts - self.hi), 0.0)
        box = np.linalg.norm(outside, axis=1)
        out = box.astype(np.float32)
        near = np.nonzero(box < self.margin)[0]
        if len(near):
            dist, _, _ = self.closest(pts[near])
            wind = igl.fast_winding_number(self.vertices, self.faces, pts[near])
            out[near] = np.where(wind > 0.5, -dist, dist).astype(np.float32)
        return out


# ------------------------------------------------------------------------------------------ the body


class BodySDF:
    """Neck stem, shoulders and upper chest in the root joint's frame, cut flat at ``cut_y``.

    Args:
        params: the bust proportions.
        neck_centre: (3,) float centre of the head mesh's open neck ring, root frame, metres.
        neck_normal: (3,) float unit normal of the ring's plane, pointing up into the head.
        neck_radii: (2,) float half-width (x) and half-depth (z) of the ring.
        root_inverse: (4, 4) posed-to-root-frame transform (the inverse of the root joint's
            rest-to-posed transform).
    """

    def __init__(
        self,
        params: BodyParams,
        neck_centre: np.ndarray,
        neck_normal: np.ndarray,
        neck_radii: np.ndarray,
        root_inverse: np.ndarray,
    ) -> None:
        self.p = params
        self.neck_centre = np.asarray(neck_centre, np.float64)
        self.neck_normal = np.asarray(neck_normal, np.float64)
        self.neck_radii = np.asarray(neck_radii, np.float64)
        self.root_inverse = np.asarray(root_inverse, np.float64)

    def local(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points in the root frame."""
        return transform_points(self.root_inverse, points)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N,) float32 signed distance of the bust (without the flat cut, see `cut`)."""
        p = self.local(points)
        b = self.p
        cx, cy, cz = self.neck_centre
        rx, rz = self.neck_radii
        # neck stem: continues the head mesh's neck ring downwards (its top follows the ring's
        # plane, 3 mm inside the mesh) and widens into the trapezius
        height = (p - self.neck_centre) @ self.neck_normal
        flare = 1.0 + 0.35 * np.clip(-height / 0.05, 0.0, 1.0)
        q = np.stack([(p[:, 0] - cx) / (rx * flare), (p[:, 2] - cz) / (rz * flare)], axis=1)
        radial = (np.linalg.norm(q, axis=1) - 1.0) * min(rx, rz)
        stem = np.maximum(radial, np.maximum(height - 0.003, b.cut_y - 0.05 - p[:, 1]))
        # shoulders: capsules from beside the neck base to the shoulder tips, and a chest ellipsoid
        inner = np.array([0.045, b.shoulder_y * 0.35, cz - 0.01])
        tip = np.array([b.shoulder_x, b.shoulder_y, cz - 0.015])
        left = sdf_capsule(p, inner, tip, b.shoulder_radius * 0.8, b.shoulder_radius)
        right = sdf_capsule(p, inner * [-1, 1, 1], tip * [-1, 1, 1], b.shoulder_radius * 0.8, b.shoulder_radius)
        # upper arms hang from the shoulder tips through the cut, so the bust ends in a flat section
        elbow = np.array([b.shoulder_x + 0.008, b.cut_y - 0.06, cz - 0.02])
        arm_l = sdf_capsule(p, tip, elbow, b.shoulder_radius * 0.95, b.shoulder_radius * 0.85)
        arm_r = sdf_capsule(p, tip * [-1, 1, 1], elbow * [-1, 1, 1], b.shoulder_radius * 0.95, b.shoulder_radius * 0.85)
        chest_c = np.array([0.0, b.shoulder_y - 0.07, cz + b.chest_z])
        chest = sdf_ellipsoid(p, chest_c, np.array([b.chest_width, 0.11, b.chest_depth]))
        shoulders = smooth_min(smooth_min(left, arm_l, 0.02), smooth_min(right, arm_r, 0.02), 0.03)
        torso = smooth_min(shoulders, chest, 0.05)
        return smooth_min(stem, torso, 0.035).astype(np.float32)

    def cut(self, points: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Apply the flat bust cut (a plane at ``cut_y`` in the root frame) to any field."""
        p = self.local(points)
        return np.maximum(values, (self.p.cut_y - p[:, 1]).astype(np.float32))


# ------------------------------------------------------------------------------------------ the union


class HairField(Protocol):
    """What `BustSDF` needs from a hair model (`pipeline.data.synth.hair.HairSDF`)."""

    def __call__(self, points: np.ndarray, head: np.ndarray) -> np.ndarray: ...


@dataclass
class Eyes:
    """Two analytic eyeballs: centres (2, 3) at the posed eye joints, radii (2,), metres."""

    centres: np.ndarray
    radii: np.ndarray

    def __call__(self, points: np.ndarray) -> np.ndarray:
        left = sdf_sphere(points, self.centres[0], float(self.radii[0]))
        right = sdf_sphere(points, self.centres[1], float(self.radii[1]))
        return np.minimum(left, right).astype(np.float32)


NECK_BLEND = 0.012  # fillet between head and body, metres
HAIR_BLEND = 0.003  # fillet between skin and hair


class BustSDF:
    """The scan's signed distance: head ∪ eyes, smoothly ∪ body, smoothly ∪ hair, cut flat.

    Args:
        head: SDF of the posed head skin (closed at the neck).
        eyes: the analytic eyeballs.
        body: the neck stem and shoulders.
        hair: the hair field, or None (bald).
    """

    def __init__(self, head: MeshSDF, eyes: Eyes, body: BodySDF, hair: HairField | None) -> None:
        self.head, self.eyes, self.body, self.hair = head, eyes, body, hair

    def components(self, points: np.ndarray) -> dict[str, np.ndarray]:
        """(N,) float32 per part at (N, 3) points: ``head``, ``eyes``, ``body``, ``hair`` (inf if bald)."""
        head = self.head(points)
        out = {"head": head, "eyes": self.eyes(points), "body": self.body(points)}
        if self.hair is None:
            out["hair"] = np.full(len(points), np.inf, np.float32)
        else:
            out["hair"] = self.hair(points, head).astype(np.float32)
        return out

    def combine(self, points: np.ndarray, parts: dict[str, np.ndarray]) -> np.ndarray:
        """The union of `components` (N,) float32."""
        face = np.minimum(parts["head"], parts["eyes"])
        skin = smooth_min(face, parts["body"], NECK_BLEND)
        total = skin if self.hair is None else smooth_min(skin, parts["hair"], HAIR_BLEND)
        return self.body.cut(points, total.astype(np.float32))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N,) float32 signed distance of the whole bust at (N, 3) points."""
        return self.combine(points, self.components(points))


# ------------------------------------------------------------------------------------------ evaluation


@dataclass(frozen=True)
class Lattice:
    """A regular lattice of sample points: ``origin + voxel * (i, j, k)``.

    Attributes:
        origin: (3,) float64 position of sample (0, 0, 0), metres.
        voxel: spacing, metres.
        shape: samples per axis; each is ``coarse * n + 1`` so the coarse lattices nest.
    """

    origin: np.ndarray
    voxel: float
    shape: tuple[int, int, int]

    def points(self, index: np.ndarray) -> np.ndarray:
        """(N, 3) float64 positions of (N, 3) integer lattice indices."""
        return self.origin + self.voxel * index.astype(np.float64)


def lattice_for_bounds(lo: np.ndarray, hi: np.ndarray, resolution: int, coarse: int = 4, pad: int = 2) -> Lattice:
    """A lattice with ``resolution`` voxels along the longest side of the box ``lo``..``hi``.

    The box is padded by ``pad`` voxels so the surface never touches the border, and each axis is
    rounded up to ``coarse * n + 1`` samples.
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    voxel = float((hi - lo).max()) / int(resolution)
    lo = lo - pad * voxel
    hi = hi + pad * voxel
    cells = np.ceil((hi - lo) / voxel / coarse).astype(int) * coarse
    centre = 0.5 * (lo + hi)
    origin = centre - 0.5 * cells * voxel
    return Lattice(origin=origin, voxel=voxel, shape=tuple(int(c) + 1 for c in cells))  # type: ignore[arg-type]


def _upsample2(grid: np.ndarray) -> np.ndarray:
    """Trilinear 2× refinement of a (n0, n1, n2) grid to (2 n0 - 1, 2 n1 - 1, 2 n2 - 1)."""
    out = grid
    for axis in range(3):
        n = out.shape[axis]
        shape = list(out.shape)
        shape[axis] = 2 * n - 1
        fine = np.empty(shape, out.dtype)
        even = [slice(None)] * 3
        odd = [slice(None)] * 3
        even[axis] = slice(0, None, 2)
        odd[axis] = slice(1, None, 2)
        fine[tuple(even)] = out
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(0, n - 1)
        hi[axis] = slice(1, n)
        fine[tuple(odd)] = 0.5 * (out[tuple(lo)] + out[tuple(hi)])
        out = fine
    return out


def _flag_cells(values: np.ndarray, threshold: float) -> np.ndarray:
    """(M, 3) int indices of cells with a sign change or a corner closer than ``threshold``."""
    corners = [
        values[i : values.shape[0] - 1 + i, j : values.shape[1] - 1 + j, k : values.shape[2] - 1 + k]
        for i in (0, 1)
        for j in (0, 1)
        for k in (0, 1)
    ]
    stack = np.stack(corners)
    near = np.abs(stack).min(axis=0) < threshold
    sign_change = (stack.min(axis=0) <= 0) & (stack.max(axis=0) > 0)
    return np.argwhere(near | sign_change)


def evaluate_narrow_band(
    fn: SdfFn, lattice: Lattice, strides: tuple[int, ...] = (4, 2, 1), band: float = 1.2
) -> tuple[np.ndarray, int]:
    """Evaluate a signed distance on a lattice, exactly only near the surface.

    Args:
        fn: (N, 3) float64 points → (N,) signed distances (negative inside), about 1-Lipschitz.
        lattice: the sample lattice; its shape must be ``strides[0] * n + 1`` per axis.
        strides: lattice strides from coarse to fine, each half the previous, ending at 1.
        band: cells whose nearest corner is within ``band`` cell diagonals are refined.

    Returns:
        (values with ``lattice.shape``, float32; number of points evaluated by ``fn``).
    """
    first = strides[0]
    if any((n - 1) % first for n in lattice.shape):
        raise ValueError(f"lattice shape {lattice.shape}: expected {first} * n + 1 samples per axis")
    coarse_shape = tuple((n - 1) // first + 1 for n in lattice.shape)
    idx = np.indices(coarse_shape).reshape(3, -1).T
    values = fn(lattice.points(idx * first)).astype(np.float32).reshape(coarse_shape)
    evaluated = len(idx)
    offsets = np.array([(i, j, k) for i in range(3) for j in range(3) for k in range(3) if i % 2 or j % 2 or k % 2])
    for prev, stride in zip(strides[:-1], strides[1:], strict=True):
        if prev != 2 * stride:
            raise ValueError(f"strides: each must halve the previous, got {strides}")
        cells = _flag_cells(values, band * prev * lattice.voxel * np.sqrt(3.0))
        values = _upsample2(values)
        if len(cells) == 0:
            continue
        fine = (2 * cells[:, None, :] + offsets[None]).reshape(-1, 3)
        flat = np.unique(np.ravel_multi_index(fine.T, values.shape))
        fine = np.stack(np.unravel_index(flat, values.shape), axis=1)
        values.reshape(-1)[flat] = fn(lattice.points(fine * stride)).astype(np.float32)
        evaluated += len(flat)
    return values, evaluated
