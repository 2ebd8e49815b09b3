"""Canonical surface extraction: MISE coarse-to-fine occupancy evaluation, then marching cubes.

The occupancy enters as a callable ``occupancy(points) -> logits``: points (N, 3) float32 in the
**model frame** (`pipeline.model.deformer.ModelFrame`, FLAME ×6, canonical-with-β space), logits
(N,) float, positive inside, iso-level 0 (docs/model.md §6.1). Nothing here
imports torch.

MISE (multiresolution iso-surface extraction): the final lattice has ``resolution + 1`` points
per axis; the coarsest one is ``resolution / 2**k`` cells per axis (``k`` refinements). Every
lattice point of the coarsest level is evaluated; then, level by level, only the cells whose
corners straddle the iso-level or lie within ``near`` of it, dilated by ``dilation`` cells, are
subdivided and their new lattice points evaluated. Points never evaluated get trilinear values
from the coarser level (their cells have corners of one sign, far from the level, so they hold
no surface). Marching cubes (scikit-image) runs on the completed lattice, padded by one layer of
"outside" so that a surface cut by the grid is closed by a cap half a cell outside it.

The extracted surface keeps the head component (GANHead's rule: the component whose centroid is
closest to ``centre``, unless its area is below half the largest's, then the largest) and every
other outer shell whose area is at least ``min_part_fraction`` of the head's (the eyes); the inner
walls of voids (negative enclosed volume) are dropped.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph
from skimage import measure

from pipeline.geometry.defaults import EXTRACT_MARGIN, MIN_PART_FRACTION, MISE_DILATION, MISE_NEAR

OccupancyFn = Callable[[np.ndarray], np.ndarray]

DEFAULT_CHUNK = 131_072  # points per occupancy call
HEAD_PART = "skin"
_PAD_EPS = 1e-6  # the padding shell lies at least this far below the level


@dataclass(frozen=True)
class Grid:
    """A cubic lattice of ``(resolution + 1)³`` points.

    Attributes:
        origin: (3,) model-frame coordinates of lattice point (0, 0, 0), the cube's lower corner.
        side: cube edge length, model units.
        resolution: cells per axis.
    """

    origin: tuple[float, float, float]
    side: float
    resolution: int

    @property
    def spacing(self) -> float:
        """Cell edge length, model units."""
        return self.side / self.resolution

    @property
    def n_points(self) -> int:
        """Lattice points of the dense grid, ``(resolution + 1)³``."""
        return (self.resolution + 1) ** 3

    def points(self, index: np.ndarray) -> np.ndarray:
        """Model-frame positions of lattice points.

        Args:
            index: (N, 3) int lattice coordinates in ``[0, resolution]``.

        Returns:
            (N, 3) float32 points, model frame.
        """
        origin = np.asarray(self.origin, dtype=np.float64)
        return (origin + np.asarray(index, dtype=np.float64) * self.spacing).astype(np.float32)


def grid_around(points: np.ndarray, resolution: int, margin: float = EXTRACT_MARGIN) -> Grid:
    """The cube GANHead extracts in: the bounding box's largest extent × ``margin``, centred on it.

    Args:
        points: (N, 3) float points to enclose (e.g. the subject's canonical FLAME vertices),
            model frame.
        resolution: cells per axis.
        margin: cube side / largest extent (docs/model.md §6.1: 1.1).

    Returns:
        The `Grid`.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0 or not np.isfinite(p).all():
        raise ValueError("grid_around: expected finite points")
    if resolution < 2:
        raise ValueError(f"grid_around: resolution must be at least 2, got {resolution}")
    lo, hi = p.min(axis=0), p.max(axis=0)
    side = float(np.max(hi - lo)) * float(margin)
    if side <= 0.0:
        raise ValueError("grid_around: the points have no extent")
    centre = 0.5 * (lo + hi)
    origin = centre - 0.5 * side
    return Grid((float(origin[0]), float(origin[1]), float(origin[2])), side, int(resolution))


# ------------------------------------------------------------------------------------ evaluation


@dataclass
class OccupancyGrid:
    """Logits on a completed lattice.

    Attributes:
        grid: the lattice.
        values: (R+1, R+1, R+1) float32 logits indexed [i, j, k] along x, y, z; evaluated where
            ``evaluated`` is set, trilinear from the coarser level elsewhere.
        evaluated: (R+1, R+1, R+1) bool, the occupancy callable was asked for this point.
        n_evaluations: occupancy evaluations in total.
        level_evaluations: evaluations per level, coarsest first.
        start_resolution: cells per axis of the coarsest level.
    """

    grid: Grid
    values: np.ndarray
    evaluated: np.ndarray
    n_evaluations: int
    level_evaluations: tuple[int, ...]
    start_resolution: int


def evaluate_points(occupancy: OccupancyFn, points: np.ndarray, chunk: int = DEFAULT_CHUNK) -> np.ndarray:
    """Call ``occupancy`` on ``points`` in chunks.

    Args:
        occupancy: (M, 3) float32 model-frame points → (M,) logits.
        points: (N, 3) float32 points, model frame.
        chunk: points per call.

    Returns:
        (N,) float32 logits.

    Raises:
        ValueError: the callable returned the wrong shape or non-finite values.
    """
    pts = np.ascontiguousarray(points, dtype=np.float32)
    out = np.empty(pts.shape[0], dtype=np.float32)
    for start in range(0, pts.shape[0], max(int(chunk), 1)):
        part = pts[start : start + chunk]
        logits = np.asarray(occupancy(part), dtype=np.float32).reshape(-1)
        if logits.shape[0] != part.shape[0]:
            raise ValueError(f"occupancy returned {logits.shape[0]} values for {part.shape[0]} points")
        out[start : start + part.shape[0]] = logits
    bad = ~np.isfinite(out)
    if bad.any():
        raise ValueError(f"occupancy returned {int(bad.sum())} non-finite logits")
    return out


def refinement_levels(resolution: int, start: int) -> int:
    """Refinements ``k`` such that ``resolution / 2**k`` is a whole number ≥ ``start``, largest ``k``.

    Args:
        resolution: final cells per axis.
        start: the coarsest resolution wanted (16 or 32 in the reference).

    Returns:
        ``k`` ≥ 0; the coarsest level has ``resolution // 2**k`` cells per axis.
    """
    if start < 1 or resolution < 1:
        raise ValueError(f"resolution and start must be positive, got {resolution} and {start}")
    k = 0
    while resolution % (2 ** (k + 1)) == 0 and resolution // (2 ** (k + 1)) >= start:
        k += 1
    return k


def dense_occupancy(occupancy: OccupancyFn, grid: Grid, chunk: int = DEFAULT_CHUNK) -> OccupancyGrid:
    """Evaluate every lattice point (the reference MISE is compared against).

    Args:
        occupancy: (M, 3) float32 model-frame points → (M,) logits.
        grid: the lattice.
        chunk: points per call.

    Returns:
        `OccupancyGrid` with every point evaluated.
    """
    n = grid.resolution + 1
    values = np.empty((n, n, n), dtype=np.float32)
    jk = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), axis=-1).reshape(-1, 2)
    for i in range(n):  # one x-slab at a time keeps the index arrays small
        index = np.concatenate([np.full((jk.shape[0], 1), i), jk], axis=1)
        values[i] = evaluate_points(occupancy, grid.points(index), chunk).reshape(n, n)
    evaluated = np.ones((n, n, n), dtype=bool)
    return OccupancyGrid(grid, values, evaluated, n**3, (n**3,), grid.resolution)


def _active_cells(lattice: np.ndarray, level: float, near: float, dilation: int) -> np.ndarray:
    """(n, n, n) bool cells of a (n+1)³ lattice whose corners straddle or approach ``level``."""
    n = lattice.shape[0] - 1
    lo = np.full((n, n, n), np.inf, dtype=np.float32)
    hi = np.full((n, n, n), -np.inf, dtype=np.float32)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                corner = lattice[a : n + a, b : n + b, c : n + c]
                np.minimum(lo, corner, out=lo)
                np.maximum(hi, corner, out=hi)
    active = (lo <= level) & (hi >= level)
    if near > 0.0:
        active |= (lo - level < near) & (hi - level > -near)
    if dilation > 0 and active.any():
        active = ndimage.binary_dilation(active, structure=np.ones((3, 3, 3), bool), iterations=int(dilation))
    return active


def _cell_points(active: np.ndarray) -> np.ndarray:
    """(2n+1)³ bool points of the next finer lattice that lie in (or on) an active cell."""
    n = active.shape[0]
    mark = np.zeros((2 * n + 1,) * 3, dtype=bool)
    for a in range(3):
        for b in range(3):
            for c in range(3):
                mark[a : a + 2 * n : 2, b : b + 2 * n : 2, c : c + 2 * n : 2] |= active
    return mark


def _fill_from_coarse(values: np.ndarray, evaluated: np.ndarray) -> None:
    """Trilinear values (separable, in place) for the unevaluated odd points of a (2n+1)³ lattice view."""
    # x: odd i, even j and k
    target, known = values[1::2, ::2, ::2], evaluated[1::2, ::2, ::2]
    interp = 0.5 * (values[0:-1:2, ::2, ::2] + values[2::2, ::2, ::2])
    target[~known] = interp[~known]
    # y: odd j, even k, every i
    target, known = values[:, 1::2, ::2], evaluated[:, 1::2, ::2]
    interp = 0.5 * (values[:, 0:-1:2, ::2] + values[:, 2::2, ::2])
    target[~known] = interp[~known]
    # z: odd k, every i and j
    target, known = values[:, :, 1::2], evaluated[:, :, 1::2]
    interp = 0.5 * (values[:, :, 0:-1:2] + values[:, :, 2::2])
    target[~known] = interp[~known]


def mise_occupancy(
    occupancy: OccupancyFn,
    grid: Grid,
    start: int = 32,
    *,
    level: float = 0.0,
    near: float = MISE_NEAR,
    dilation: int = MISE_DILATION,
    final_dilation: int | None = None,
    chunk: int = DEFAULT_CHUNK,
) -> OccupancyGrid:
    """Coarse-to-fine occupancy evaluation on ``grid`` (MISE).

    Args:
        occupancy: (M, 3) float32 model-frame points → (M,) logits, positive inside.
        grid: the final lattice (``grid.resolution`` cells per axis).
        start: coarsest resolution wanted; the actual one is ``resolution / 2**k`` for the largest
            ``k`` keeping it a whole number ≥ ``start`` (`refinement_levels`).
        level: the iso-level (logit 0 = occupancy 0.5).
        near: cells of the coarsest level with a corner within ``near`` of ``level`` are refined
            even without a sign change (logit units; 0 refines sign changes only); the margin
            halves with every level, as a Lipschitz bound on the field shrinks with the cell.
        dilation: active cells are grown by this many cells per level before refining.
        final_dilation: the dilation of the last refinement (to the final lattice); None =
            ``dilation``. The coarser levels' dilation already brings thin features into the
            refined band; the last level's only widens it where the surface is known.
        chunk: points per occupancy call.

    Returns:
        `OccupancyGrid`; ``values`` is complete (evaluated or interpolated) at every point.
    """
    k = refinement_levels(grid.resolution, start)
    step = 2**k
    n = grid.resolution + 1
    values = np.zeros((n, n, n), dtype=np.float32)
    evaluated = np.zeros((n, n, n), dtype=bool)
    counts: list[int] = []

    def evaluate(view_index: np.ndarray, stride: int) -> None:
        idx = view_index * stride
        vals = evaluate_points(occupancy, grid.points(idx), chunk)
        values[idx[:, 0], idx[:, 1], idx[:, 2]] = vals
        evaluated[idx[:, 0], idx[:, 1], idx[:, 2]] = True
        counts.append(int(idx.shape[0]))

    coarse = grid.resolution // step + 1
    evaluate(np.stack(np.meshgrid(*(np.arange(coarse),) * 3, indexing="ij"), axis=-1).reshape(-1, 3), step)
    coarsest = step
    while step > 1:
        margin = near * step / coarsest  # a Lipschitz bound on the field shrinks with the cell
        half = step // 2
        grow = dilation if final_dilation is None or half > 1 else final_dilation
        active = _active_cells(values[::step, ::step, ::step], level, margin, grow)
        need = _cell_points(active) & ~evaluated[::half, ::half, ::half]
        evaluate(np.argwhere(need), half)
        _fill_from_coarse(values[::half, ::half, ::half], evaluated[::half, ::half, ::half])
        step = half
    start_res = grid.resolution // 2**k
    return OccupancyGrid(grid, values, evaluated, int(sum(counts)), tuple(counts), start_res)


# ------------------------------------------------------------------------------- marching cubes


def marching_cubes(values: np.ndarray, grid: Grid, level: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The iso-surface of a completed lattice, closed at the grid boundary.

    Args:
        values: (R+1, R+1, R+1) float logits, positive inside.
        grid: the lattice they live on.
        level: the iso-level.

    Returns:
        (V, 3) float32 points (model frame) and (F, 3) int32 faces, counter-clockwise seen from
        outside; faces with a repeated vertex are dropped. Empty arrays when nothing is inside.
    """
    vals = np.asarray(values, dtype=np.float32)
    if not (vals > level).any():
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    # Close surfaces cut by the grid: each outside padding value mirrors its neighbour below the
    # level, so a cut surface gets a cap half a cell outside the grid with well-shaped triangles.
    padded = np.pad(vals, 1, mode="edge")
    shell = np.ones(padded.shape, dtype=bool)
    shell[1:-1, 1:-1, 1:-1] = False
    padded[shell] = level - np.abs(padded[shell] - level) - _PAD_EPS
    verts, faces, _, _ = measure.marching_cubes(padded, level=level, gradient_direction="ascent")
    origin = np.asarray(grid.origin, dtype=np.float64)
    points = origin + (verts.astype(np.float64) - 1.0) * grid.spacing
    faces = np.asarray(faces, dtype=np.int64)
    keep = (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])
    return points.astype(np.float32), faces[keep].astype(np.int32)


# ----------------------------------------------------------------------------------- topology


def is_watertight(faces: np.ndarray) -> bool:
    """Closed, manifold and consistently oriented: every directed edge occurs once, and so does its reverse.

    Args:
        faces: (F, 3) int triangles.
    """
    f = np.asarray(faces, dtype=np.int64)
    if f.shape[0] == 0:
        return False
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    n = int(f.max()) + 1
    keys = a * n + b
    unique, counts = np.unique(keys, return_counts=True)
    if np.any(counts != 1):
        return False
    reverse = np.sort(b * n + a)
    return bool(np.array_equal(unique, reverse))


def face_components(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, int]:
    """Connected components of a triangle mesh (faces sharing a vertex are connected).

    Args:
        faces: (F, 3) int triangles.
        n_vertices: V.

    Returns:
        (F,) int64 component label per face and the number of components (labels are renumbered
        by first occurrence in face order, so they are deterministic).
    """
    f = np.asarray(faces, dtype=np.int64)
    if f.shape[0] == 0:
        return np.zeros(0, np.int64), 0
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    adj = sparse.coo_matrix((np.ones(rows.shape[0], np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    _, vertex_label = csgraph.connected_components(adj, directed=False)
    label = vertex_label[f[:, 0]]
    _, first, inverse = np.unique(label, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))
    return order[inverse].astype(np.int64), int(first.shape[0])


def face_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 triangle areas (units of ``points`` squared)."""
    tri = np.asarray(points, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


@dataclass
class Surface:
    """The extracted canonical surface (the full-resolution source for baking).

    Attributes:
        points: (V, 3) float32, model frame, canonical-with-β space.
        faces: (F, 3) int32, counter-clockwise seen from outside.
        part_ids: (F,) int32 index into ``part_names`` per face.
        part_names: ``skin`` (the head component) first, then e.g. ``left_eye``, ``right_eye``.
        watertight: every kept component is closed, manifold and consistently oriented.
        n_evaluations: occupancy evaluations spent.
        n_dense: evaluations a dense grid of the same resolution would need.
        grid: the lattice it was extracted on.
    """

    points: np.ndarray
    faces: np.ndarray
    part_ids: np.ndarray
    part_names: tuple[str, ...]
    watertight: bool
    n_evaluations: int
    n_dense: int
    grid: Grid

    @property
    def evaluation_ratio(self) -> float:
        """``n_evaluations / n_dense``."""
        return self.n_evaluations / max(self.n_dense, 1)

    def part_faces(self) -> dict[str, np.ndarray]:
        """Part name → (F_k,) int32 face indices."""
        return {name: np.nonzero(self.part_ids == i)[0].astype(np.int32) for i, name in enumerate(self.part_names)}


def select_parts(
    points: np.ndarray,
    faces: np.ndarray,
    *,
    centre: np.ndarray | None = None,
    min_part_fraction: float = MIN_PART_FRACTION,
    anchors: Mapping[str, np.ndarray] | None = None,
    drop_unanchored: bool = False,
) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Keep the head component and the components large enough to be parts (the eyes).

    Only outer shells (positive enclosed volume) qualify; the inner walls of voids are dropped.

    Args:
        points: (V, 3) float vertices, model frame.
        faces: (F, 3) int triangles.
        centre: (3,) model-frame point the head is closest to; None = the origin.
        min_part_fraction: a further component is kept when its area is at least this fraction
            of the head component's.
        anchors: part name → (3,) model-frame point (e.g. ``left_eye`` → the eye joint); each kept
            extra component takes the nearest unused anchor within twice its radius, else
            ``part_<k>``.
        drop_unanchored: keep an extra component only when an anchor lies within its own radius
            (an eyeball around its eye joint); the rest, such as blobs a model leaves in empty
            space, are dropped instead of becoming ``part_<k>``.

    Returns:
        (F_kept,) int64 indices of the kept faces (in input order), (F_kept,) int32 part id per
        kept face, and the part names (``skin`` first).
    """
    f = np.asarray(faces, dtype=np.int64)
    p = np.asarray(points, dtype=np.float64)
    if f.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int32), (HEAD_PART,)
    label, n_comp = face_components(f, p.shape[0])
    area = face_areas(p, f)
    comp_area = np.bincount(label, weights=area, minlength=n_comp)
    centroids = (
        np.stack(
            [np.bincount(label, weights=area * p[f].mean(axis=1)[:, d], minlength=n_comp) for d in range(3)], axis=1
        )
        / np.maximum(comp_area, 1e-30)[:, None]
    )
    tri = p[f]
    volume = np.bincount(label, weights=np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0)
    shells = volume > 0.0  # closed outer shells; negative volumes are voids inside another shell
    if not shells.any():
        shells[:] = True
    target = np.zeros(3) if centre is None else np.asarray(centre, dtype=np.float64)
    dist = np.where(shells, np.linalg.norm(centroids - target, axis=1), np.inf)
    closest = int(np.argmin(dist))
    largest = int(np.argmax(np.where(shells, comp_area, -1.0)))
    head = closest if comp_area[closest] >= 0.5 * comp_area[largest] else largest
    extras = [c for c in np.argsort(-comp_area, kind="stable") if c != head and shells[c]]
    extras = [int(c) for c in extras if comp_area[c] >= min_part_fraction * comp_area[head]]
    names = [HEAD_PART]
    comp_part = {head: 0}
    free = dict(anchors or {})
    for c in extras:
        members = np.unique(f[label == c])
        radius = float(np.linalg.norm(p[members] - centroids[c], axis=1).max())
        best, best_d = None, np.inf
        for name, point in free.items():
            d = float(np.linalg.norm(np.asarray(point, dtype=np.float64) - centroids[c]))
            if d < best_d:
                best, best_d = name, d
        if best is not None and best_d <= (1.0 if drop_unanchored else 2.0) * radius:
            names.append(best)
            del free[best]
        elif drop_unanchored:
            continue
        else:
            names.append(f"part_{len(names)}")
        comp_part[c] = len(names) - 1
    keep = np.nonzero(np.isin(label, list(comp_part)))[0]
    part = np.array([comp_part[int(c)] for c in label[keep]], dtype=np.int32) if keep.size else np.zeros(0, np.int32)
    return keep.astype(np.int64), part, tuple(names)


def compact(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices (keeping the order of the rest).

    Args:
        points: (V, 3) float vertices.
        faces: (F, 3) int triangles.

    Returns:
        (V', 3) points and (F, 3) int32 faces renumbered into them.
    """
    f = np.asarray(faces, dtype=np.int64)
    used = np.zeros(points.shape[0], dtype=bool)
    used[f.reshape(-1)] = True
    remap = np.cumsum(used) - 1
    return np.asarray(points)[used], remap[f].astype(np.int32)


def surface_from_grid(
    occ: OccupancyGrid,
    *,
    level: float = 0.0,
    centre: np.ndarray | None = None,
    min_part_fraction: float = MIN_PART_FRACTION,
    anchors: Mapping[str, np.ndarray] | None = None,
    drop_unanchored: bool = False,
) -> Surface:
    """Marching cubes on a completed lattice, then the head component and its parts.

    Args:
        occ: the evaluated lattice (`mise_occupancy` or `dense_occupancy`).
        level: the iso-level.
        centre, min_part_fraction, anchors, drop_unanchored: see `select_parts`.

    Returns:
        The `Surface` (empty arrays when nothing is inside).
    """
    points, faces = marching_cubes(occ.values, occ.grid, level)
    keep, part, names = select_parts(
        points,
        faces,
        centre=centre,
        min_part_fraction=min_part_fraction,
        anchors=anchors,
        drop_unanchored=drop_unanchored,
    )
    if keep.size == 0:
        return Surface(points[:0], faces[:0], part, names, False, occ.n_evaluations, occ.grid.n_points, occ.grid)
    pts, fcs = compact(points, faces[keep])
    return Surface(
        points=pts.astype(np.float32),
        faces=fcs,
        part_ids=part,
        part_names=names,
        watertight=is_watertight(fcs),
        n_evaluations=occ.n_evaluations,
        n_dense=occ.grid.n_points,
        grid=occ.grid,
    )


def extract_surface(
    occupancy: OccupancyFn,
    grid: Grid,
    *,
    start: int = 32,
    level: float = 0.0,
    near: float = MISE_NEAR,
    dilation: int = MISE_DILATION,
    final_dilation: int | None = None,
    dense: bool = False,
    centre: np.ndarray | None = None,
    min_part_fraction: float = MIN_PART_FRACTION,
    anchors: Mapping[str, np.ndarray] | None = None,
    drop_unanchored: bool = False,
    chunk: int = DEFAULT_CHUNK,
) -> Surface:
    """Extract the canonical surface of an occupancy field.

    Args:
        occupancy: (M, 3) float32 model-frame points → (M,) logits, positive inside.
        grid: the final lattice (e.g. `grid_around` the canonical FLAME vertices at 256).
        start: coarsest MISE resolution wanted (see `mise_occupancy`).
        level: the iso-level.
        near: MISE refinement margin around the level, logit units.
        dilation: MISE cell dilation per level.
        final_dilation: MISE dilation of the last level (None = ``dilation``, see `mise_occupancy`).
        dense: evaluate every lattice point instead (the reference MISE is checked against).
        centre: (3,) model-frame point the head component is closest to; None = the origin.
        min_part_fraction: extra components kept when their area ≥ this × the head's.
        anchors: part name → (3,) model-frame point naming the extra components.
        drop_unanchored: keep only the extra components around an anchor (see `select_parts`).
        chunk: points per occupancy call.

    Returns:
        The `Surface`, with ``n_evaluations`` spent and ``n_dense`` for comparison.
    """
    if dense:
        occ = dense_occupancy(occupancy, grid, chunk)
    else:
        occ = mise_occupancy(
            occupancy,
            grid,
            start,
            level=level,
            near=near,
            dilation=dilation,
            final_dilation=final_dilation,
            chunk=chunk,
        )
    return surface_from_grid(
        occ,
        level=level,
        centre=centre,
        min_part_fraction=min_part_fraction,
        anchors=anchors,
        drop_unanchored=drop_unanchored,
    )
