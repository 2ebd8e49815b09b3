"""Surface metrics between a ground-truth mesh S and a predicted mesh P (docs/data.md §7).

Pure numpy/scipy (trimesh only for its area-uniform sampler); no I/O, no torch. Both meshes must
be in the same frame (any similarity frame works: everything is measured after step 1).

1. **Normalise by the GT** (`normalize_by_gt`): c = bbox centre of S, s = longest bbox side of S,
   x ← (x − c)/s for both meshes, so S spans [−0.5, 0.5] along its longest side.
2. **Crop** (`crop_plane`, `crop_above`): keep what lies above the GT's bust cut (its lowest
   normalised y) + 0.02, so the flat bottom cap and the shoulders do not dominate. The plane is
   recorded in the result, in normalised units and in the input frame.
3. **Sample** (`sample_with_colors`): N area-uniform points per mesh (`trimesh.sample.sample_surface`,
   seed 0 for S, 1 for P) on the faces that reach above the plane; samples below it are dropped,
   so slightly fewer than N remain (counted in `Metrics`). Colours are interpolated
   barycentrically in raw RGB [0, 1] (vertex colours, or bilinear texture lookups at the
   interpolated UV); no per-scan min-max normalisation.
4. **Nearest neighbours** (`nearest_pairs`): one `scipy.spatial.cKDTree` per point set, queried
   with ``workers=-1``; Chamfer, F-scores and colour distances all reuse these pairs.
5. **Chamfer** (`chamfer`): L2, not squared, ½·(mean_p d(p, S) + mean_s d(s, P)); reported ×10².
6. **F-score** (`fscore`): precision = share of P within τ of S, recall = share of S within τ of P,
   F = 2PR/(P+R) (0 when P+R = 0), in %; τ = 0.05 and 0.01 (normalised units).
7. **Colour distance** (`color_distance`): ½·(mean_p |c_P(p) − c_S(nn_S(p))|₁/3 + mean_s
   |c_S(s) − c_P(nn_P(s))|₁/3), the mean absolute error per channel in [0, 1], over all pairs
   (``color``) and over pairs closer than τ = 0.05 only (``color_tau``).

**Face region** (``face_mask``): a (V,) bool mask over the GT's vertices. A GT sample belongs to
the region when its triangle's corner of largest barycentric weight does; a predicted sample
belongs to it when its nearest GT sample does. Region metrics average the full-set nearest
distances over the region's samples only (the neighbours are still searched in the other whole
set), so the region's border does not create false misses. How the eval builds the mask from a
FLAME-layout fit is documented in `pipeline.eval.fit_eval`.

Empty sets (a prediction entirely below the plane, an empty region) give NaN distances and
F-scores of 0; a mesh without colours gives NaN colour distances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

TAU = 0.05  # F-score threshold, normalised units (the headline one)
TAU_FINE = 0.01  # secondary, stricter threshold
CROP_MARGIN = 0.02  # normalised units above the GT's bust cut
SEED_GT = 0
SEED_PRED = 1
DEFAULT_POINTS = 100_000


# ------------------------------------------------------------------------------------------ meshes


@dataclass(frozen=True)
class ColoredMesh:
    """A triangle mesh with optional colour: vertex colours or a UV texture.

    Attributes:
        vertices: (V, 3) float positions (any frame; both meshes of a comparison share it).
        faces: (F, 3) int triangles.
        vertex_colors: (V, 3) RGB, float in [0, 1] or uint8 (divided by 255), or None.
        uvs: (T, 2) float texture coordinates, origin bottom-left, or None.
        uv_faces: (F, 3) int indices into ``uvs`` per face corner, or None (then ``uvs`` is per vertex).
        texture: (H, W, 3) RGB, float in [0, 1] or uint8, row 0 at the top (v = 1), or None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    uvs: np.ndarray | None = None
    uv_faces: np.ndarray | None = None
    texture: np.ndarray | None = None

    @property
    def has_color(self) -> bool:
        """True when colours can be interpolated (a texture with UVs, or vertex colours)."""
        return (self.texture is not None and self.uvs is not None) or self.vertex_colors is not None

    def with_vertices(self, vertices: np.ndarray) -> ColoredMesh:
        """The same mesh (topology, colours) at new (V, 3) positions."""
        return ColoredMesh(vertices, self.faces, self.vertex_colors, self.uvs, self.uv_faces, self.texture)


def _unit_rgb(values: np.ndarray) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype == np.uint8:
        return arr[..., :3].astype(np.float64) / 255.0
    return arr[..., :3].astype(np.float64)


def texture_lookup(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup with clamp-to-edge.

    Args:
        texture: (H, W, 3) RGB, float in [0, 1] or uint8, row 0 at the top (v = 1).
        uv: (N, 2) float texture coordinates, origin bottom-left; clamped to [0, 1].

    Returns:
        (N, 3) float64 RGB in [0, 1].
    """
    tex = _unit_rgb(texture)
    h, w = tex.shape[:2]
    x = np.clip(uv[:, 0], 0.0, 1.0) * w - 0.5
    y = (1.0 - np.clip(uv[:, 1], 0.0, 1.0)) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    xa, xb = np.clip(x0, 0, w - 1).astype(np.int64), np.clip(x0 + 1, 0, w - 1).astype(np.int64)
    ya, yb = np.clip(y0, 0, h - 1).astype(np.int64), np.clip(y0 + 1, 0, h - 1).astype(np.int64)
    top = tex[ya, xa] * (1 - fx) + tex[ya, xb] * fx
    bottom = tex[yb, xa] * (1 - fx) + tex[yb, xb] * fx
    return np.clip(top * (1 - fy) + bottom * fy, 0.0, 1.0)


def interpolate_colors(mesh: ColoredMesh, face_index: np.ndarray, bary: np.ndarray) -> np.ndarray | None:
    """Colours at surface points given by face and barycentric weights.

    Args:
        mesh: the mesh.
        face_index: (N,) int face of each point.
        bary: (N, 3) float barycentric weights of the face's corners.

    Returns:
        (N, 3) float64 RGB in [0, 1] (texture if there is one, else vertex colours), or None.
    """
    faces = np.asarray(mesh.faces, np.int64)
    if mesh.texture is not None and mesh.uvs is not None:
        uvs = np.asarray(mesh.uvs, np.float64)
        corners = faces if mesh.uv_faces is None else np.asarray(mesh.uv_faces, np.int64)
        uv = np.einsum("nk,nkc->nc", bary, uvs[corners[face_index]])
        return texture_lookup(mesh.texture, uv)
    if mesh.vertex_colors is not None:
        rgb = _unit_rgb(mesh.vertex_colors)
        return np.clip(np.einsum("nk,nkc->nc", bary, rgb[faces[face_index]]), 0.0, 1.0)
    return None


# ------------------------------------------------------------------------------------------ steps 1-3


@dataclass(frozen=True)
class GtNormalization:
    """``x_normalised = (x − centre) / scale`` with the GT's bbox centre and longest bbox side.

    Attributes:
        centre: (3,) float64 bbox centre of the GT, input frame.
        scale: longest bbox side of the GT, input units.
    """

    centre: np.ndarray
    scale: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) input-frame points → (N, 3) float64 normalised points."""
        return (np.asarray(points, np.float64) - self.centre) / self.scale

    def invert(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) normalised points → (N, 3) float64 input-frame points."""
        return np.asarray(points, np.float64) * self.scale + self.centre


def normalize_by_gt(gt_vertices: np.ndarray) -> GtNormalization:
    """The normalisation that maps the GT's bbox to longest side 1, centred at the origin.

    Args:
        gt_vertices: (V, 3) float GT vertices, input frame.

    Raises:
        ValueError: no vertices, non-finite values or a zero-size bbox.
    """
    v = np.asarray(gt_vertices, np.float64).reshape(-1, 3)
    if len(v) == 0 or not np.isfinite(v).all():
        raise ValueError("normalize_by_gt: the GT needs finite vertices")
    lo, hi = v.min(axis=0), v.max(axis=0)
    scale = float((hi - lo).max())
    if not scale > 0:
        raise ValueError("normalize_by_gt: the GT's bbox has zero size")
    return GtNormalization(centre=0.5 * (lo + hi), scale=scale)


def crop_plane(gt_normalized_vertices: np.ndarray, margin: float = CROP_MARGIN) -> float:
    """The crop height: the GT's lowest normalised y (its bust cut) + ``margin``.

    Args:
        gt_normalized_vertices: (V, 3) float GT vertices after `normalize_by_gt`.
        margin: normalised units above the cut.
    """
    return float(np.asarray(gt_normalized_vertices)[:, 1].min()) + float(margin)


def crop_above(points: np.ndarray, plane_y: float) -> np.ndarray:
    """(N,) bool: the points of an (N, 3) float array that lie strictly above ``y = plane_y``."""
    return np.asarray(points)[:, 1] > plane_y


@dataclass(frozen=True)
class SurfaceSamples:
    """Area-uniform surface samples of a mesh, above a crop plane.

    Attributes:
        points: (K, 3) float64 positions (the frame of the vertices given to `sample_with_colors`).
        colors: (K, 3) float64 RGB in [0, 1], or None when the mesh has no colour.
        face_index: (K,) int64 face of each sample.
        bary: (K, 3) float64 barycentric weights in that face.
        drawn: N, samples drawn before the points below the plane were dropped.
    """

    points: np.ndarray
    colors: np.ndarray | None
    face_index: np.ndarray
    bary: np.ndarray
    drawn: int

    def subset(self, keep: np.ndarray) -> SurfaceSamples:
        """The samples where the (K,) bool ``keep`` is true."""
        return SurfaceSamples(
            self.points[keep],
            None if self.colors is None else self.colors[keep],
            self.face_index[keep],
            self.bary[keep],
            self.drawn,
        )


def sample_with_colors(
    mesh: ColoredMesh, count: int, seed: int, above_y: float | None = None, vertices: np.ndarray | None = None
) -> SurfaceSamples:
    """Area-uniform samples with barycentric colours (`trimesh.sample.sample_surface`, seeded).

    Args:
        mesh: the mesh (its colours are used).
        count: N, samples to draw (on the faces that reach above ``above_y``).
        seed: the sampler's seed (`SEED_GT` for the GT, `SEED_PRED` for a prediction).
        above_y: crop plane: faces entirely at or below it are not drawn from and samples at or
            below it are dropped; None keeps everything.
        vertices: (V, 3) float positions to sample instead of ``mesh.vertices`` (e.g. normalised ones).

    Returns:
        `SurfaceSamples` in the frame of the positions used.
    """
    import trimesh

    v = np.asarray(mesh.vertices if vertices is None else vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    empty = SurfaceSamples(np.zeros((0, 3)), None if not mesh.has_color else np.zeros((0, 3)),
                           np.zeros(0, np.int64), np.zeros((0, 3)), int(count))  # fmt: skip
    if len(f) == 0 or count <= 0:
        return empty
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if above_y is not None:
        area = np.where(tri[:, :, 1].max(axis=1) > above_y, area, 0.0)
    if not area.sum() > 0:
        return empty
    tm = trimesh.Trimesh(v, f, process=False, validate=False)
    points, face_index, bary = trimesh.sample.sample_surface(
        tm, int(count), face_weight=area, return_barycentric=True, seed=seed
    )
    points = np.asarray(points, np.float64)
    face_index = np.asarray(face_index, np.int64)
    bary = np.asarray(bary, np.float64)
    colors = interpolate_colors(mesh, face_index, bary)
    samples = SurfaceSamples(points, colors, face_index, bary, int(count))
    return samples if above_y is None else samples.subset(crop_above(points, above_y))


# ------------------------------------------------------------------------------------------ steps 4-7


@dataclass(frozen=True)
class NearestPairs:
    """Nearest neighbours both ways between predicted samples P and GT samples S.

    Attributes:
        pred_ids: (Kp,) int64 the P samples considered (all, or a region's).
        pred_dist: (Kp,) float64 distance of each to its nearest S sample (over all of S).
        pred_nn: (Kp,) int64 index of that S sample.
        gt_ids: (Ks,) int64 the S samples considered.
        gt_dist: (Ks,) float64 distance of each to its nearest P sample (over all of P).
        gt_nn: (Ks,) int64 index of that P sample.
    """

    pred_ids: np.ndarray
    pred_dist: np.ndarray
    pred_nn: np.ndarray
    gt_ids: np.ndarray
    gt_dist: np.ndarray
    gt_nn: np.ndarray

    def subset(self, pred_keep: np.ndarray, gt_keep: np.ndarray) -> NearestPairs:
        """Only the pairs of the P samples with (Kp,) bool ``pred_keep`` and S samples with (Ks,) ``gt_keep``."""
        return NearestPairs(
            self.pred_ids[pred_keep],
            self.pred_dist[pred_keep],
            self.pred_nn[pred_keep],
            self.gt_ids[gt_keep],
            self.gt_dist[gt_keep],
            self.gt_nn[gt_keep],
        )


def nearest_pairs(pred_points: np.ndarray, gt_points: np.ndarray) -> NearestPairs:
    """Nearest neighbours both ways (two `scipy.spatial.cKDTree`, queried with ``workers=-1``).

    Args:
        pred_points: (Kp, 3) float P samples.
        gt_points: (Ks, 3) float S samples, same frame.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(pred_points, np.float64).reshape(-1, 3)
    s = np.asarray(gt_points, np.float64).reshape(-1, 3)
    ids_p, ids_s = np.arange(len(p)), np.arange(len(s))
    if len(p) == 0 or len(s) == 0:
        return NearestPairs(ids_p, np.full(len(p), np.inf), np.zeros(len(p), np.int64),
                            ids_s, np.full(len(s), np.inf), np.zeros(len(s), np.int64))  # fmt: skip
    d_p, nn_p = cKDTree(s).query(p, workers=-1)
    d_s, nn_s = cKDTree(p).query(s, workers=-1)
    return NearestPairs(ids_p, d_p, nn_p.astype(np.int64), ids_s, d_s, nn_s.astype(np.int64))


def chamfer(pairs: NearestPairs) -> float:
    """Symmetric Chamfer distance ½·(mean_p d(p, S) + mean_s d(s, P)), L2 not squared; NaN if a side is empty."""
    if len(pairs.pred_dist) == 0 or len(pairs.gt_dist) == 0:
        return math.nan
    return 0.5 * (float(pairs.pred_dist.mean()) + float(pairs.gt_dist.mean()))


@dataclass(frozen=True)
class FScore:
    """F-score at a threshold.

    Attributes:
        tau: the threshold (units of the distances).
        precision: % of P samples within ``tau`` of S.
        recall: % of S samples within ``tau`` of P.
        fscore: 2PR/(P+R) in %, 0 when P+R = 0.
    """

    tau: float
    precision: float
    recall: float
    fscore: float


def fscore(pairs: NearestPairs, tau: float = TAU) -> FScore:
    """F-score at ``tau`` (strictly closer than ``tau`` counts); an empty side has precision/recall 0."""
    precision = float((pairs.pred_dist < tau).mean()) if len(pairs.pred_dist) else 0.0
    recall = float((pairs.gt_dist < tau).mean()) if len(pairs.gt_dist) else 0.0
    f = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return FScore(float(tau), 100.0 * precision, 100.0 * recall, 100.0 * f)


def color_distance(
    pairs: NearestPairs, pred_colors: np.ndarray | None, gt_colors: np.ndarray | None, tau: float | None = None
) -> float:
    """½·(mean_p |c_P(p) − c_S(nn_S(p))|₁/3 + mean_s |c_S(s) − c_P(nn_P(s))|₁/3), over the Chamfer pairs.

    Args:
        pairs: from `nearest_pairs` (possibly a region's `NearestPairs.subset`).
        pred_colors: (Kp_all, 3) float RGB in [0, 1] of every P sample, or None.
        gt_colors: (Ks_all, 3) float RGB in [0, 1] of every S sample, or None.
        tau: count only pairs closer than this; None counts all pairs.

    Returns:
        Mean absolute error per channel in [0, 1]; NaN without colours or without pairs on a side.
    """
    if pred_colors is None or gt_colors is None:
        return math.nan
    keep_p = np.ones(len(pairs.pred_dist), bool) if tau is None else pairs.pred_dist < tau
    keep_s = np.ones(len(pairs.gt_dist), bool) if tau is None else pairs.gt_dist < tau
    if not keep_p.any() or not keep_s.any():
        return math.nan
    err_p = np.abs(pred_colors[pairs.pred_ids[keep_p]] - gt_colors[pairs.pred_nn[keep_p]]).mean(axis=1)
    err_s = np.abs(gt_colors[pairs.gt_ids[keep_s]] - pred_colors[pairs.gt_nn[keep_s]]).mean(axis=1)
    return 0.5 * (float(err_p.mean()) + float(err_s.mean()))


# ------------------------------------------------------------------------------------------ results


SUMMARY_KEYS = ("chamfer_x100", "fscore_005", "fscore_001", "color")


def _json_number(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), 6)


@dataclass(frozen=True)
class Metrics:
    """The metrics of one comparison (normalised units, see the module docstring).

    Attributes:
        chamfer_x100: Chamfer distance × 10².
        fscore_005: F-score at τ = 0.05, %.
        fscore_001: F-score at τ = 0.01, %.
        color: colour distance over all pairs (mean absolute error per channel, [0, 1]).
        color_tau: colour distance over pairs closer than τ = 0.05.
        precision_005: % of predicted samples within 0.05 of the GT.
        recall_005: % of GT samples within 0.05 of the prediction.
        crop_y: the crop plane y, normalised units.
        crop_y_input: the same plane in the input frame.
        centre: (3,) the GT's bbox centre, input frame.
        scale: the GT's longest bbox side, input units.
        n_gt: GT samples used.
        n_pred: predicted samples used.
        drawn: samples drawn per mesh before cropping.
    """

    chamfer_x100: float
    fscore_005: float
    fscore_001: float
    color: float
    color_tau: float
    precision_005: float
    recall_005: float
    crop_y: float
    crop_y_input: float
    centre: np.ndarray = field(repr=False)
    scale: float
    n_gt: int
    n_pred: int
    drawn: int

    def summary(self) -> dict[str, float | None]:
        """``{"chamfer_x100", "fscore_005", "fscore_001", "color"}`` (None for NaN), JSON-ready."""
        return {k: _json_number(getattr(self, k)) for k in SUMMARY_KEYS}

    def to_dict(self) -> dict[str, object]:
        """Every field, JSON-ready (NaN → None, arrays → lists)."""
        out: dict[str, object] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, np.ndarray):
                out[name] = [round(float(x), 9) for x in value]
            elif isinstance(value, int | np.integer):
                out[name] = int(value)
            else:
                out[name] = _json_number(float(value))
        return out


@dataclass(frozen=True)
class RegionMetrics:
    """`Metrics` of the whole avatar and of the face region, from one set of samples.

    Attributes:
        full: everything above the crop plane.
        face: the GT's face region (None when no face mask was given).
    """

    full: Metrics
    face: Metrics | None


def _metrics(
    pairs: NearestPairs,
    pred: SurfaceSamples,
    gt: SurfaceSamples,
    norm: GtNormalization,
    plane: float,
) -> Metrics:
    coarse, fine = fscore(pairs, TAU), fscore(pairs, TAU_FINE)
    return Metrics(
        chamfer_x100=100.0 * chamfer(pairs),
        fscore_005=coarse.fscore,
        fscore_001=fine.fscore,
        color=color_distance(pairs, pred.colors, gt.colors),
        color_tau=color_distance(pairs, pred.colors, gt.colors, TAU),
        precision_005=coarse.precision,
        recall_005=coarse.recall,
        crop_y=plane,
        crop_y_input=float(plane * norm.scale + norm.centre[1]),
        centre=norm.centre,
        scale=norm.scale,
        n_gt=len(pairs.gt_dist),
        n_pred=len(pairs.pred_dist),
        drawn=gt.drawn,
    )


def face_region_samples(gt: SurfaceSamples, gt_faces: np.ndarray, face_mask: np.ndarray) -> np.ndarray:
    """(K,) bool: GT samples whose triangle corner of largest barycentric weight is in the (V,) bool ``face_mask``."""
    corner = np.asarray(gt_faces, np.int64)[gt.face_index, np.argmax(gt.bary, axis=1)]
    return np.asarray(face_mask, bool)[corner]


def compare_regions(
    gt: ColoredMesh,
    pred: ColoredMesh,
    n: int = DEFAULT_POINTS,
    face_mask: np.ndarray | None = None,
    crop_margin: float | None = CROP_MARGIN,
) -> RegionMetrics:
    """Full-avatar and face-region metrics of ``pred`` against ``gt`` from one sampling.

    Args:
        gt: the ground truth S (its bbox normalises both).
        pred: the prediction P, same frame.
        n: samples drawn per mesh (before the crop).
        face_mask: (V_gt,) bool face region on the GT's vertices, or None (then ``face`` is None).
        crop_margin: normalised units above the GT's bust cut; None disables the crop (closed test
            shapes), and the recorded plane is then −inf.

    Raises:
        ValueError: a bad GT (see `normalize_by_gt`) or a face mask of the wrong length.
    """
    norm = normalize_by_gt(gt.vertices)
    gt_v, pred_v = norm.apply(gt.vertices), norm.apply(pred.vertices)
    plane = -math.inf if crop_margin is None else crop_plane(gt_v, crop_margin)
    above = None if crop_margin is None else plane
    s = sample_with_colors(gt, n, SEED_GT, above, vertices=gt_v)
    p = sample_with_colors(pred, n, SEED_PRED, above, vertices=pred_v)
    pairs = nearest_pairs(p.points, s.points)
    full = _metrics(pairs, p, s, norm, plane)
    if face_mask is None:
        return RegionMetrics(full, None)
    mask = np.asarray(face_mask, bool)
    if mask.shape != (len(gt_v),):
        raise ValueError(f"face_mask: expected shape ({len(gt_v)},), got {mask.shape}")
    gt_in = face_region_samples(s, gt.faces, mask)
    pred_in = gt_in[pairs.pred_nn] if len(s.points) else np.zeros(len(p.points), bool)
    face = _metrics(pairs.subset(pred_in, gt_in), p, s, norm, plane)
    return RegionMetrics(full, face)


def compare_meshes(
    gt: ColoredMesh,
    pred: ColoredMesh,
    n: int = DEFAULT_POINTS,
    face_mask: np.ndarray | None = None,
    crop_margin: float | None = CROP_MARGIN,
) -> Metrics:
    """Metrics of ``pred`` against ``gt``: the whole avatar, or the GT's face region when ``face_mask`` is given.

    Args:
        gt: the ground truth S (its bbox normalises both).
        pred: the prediction P, same frame.
        n: samples drawn per mesh (before the crop).
        face_mask: (V_gt,) bool face region on the GT's vertices, or None for the whole avatar.
        crop_margin: normalised units above the GT's bust cut; None disables the crop.

    Returns:
        `Metrics`; ``summary()`` gives ``{"chamfer_x100", "fscore_005", "fscore_001", "color"}``.
    """
    result = compare_regions(gt, pred, n, face_mask, crop_margin)
    return result.full if result.face is None else result.face


def distances_to(points: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(N,) float64 distance of each of (N, 3) ``points`` to the nearest of (M, 3) ``targets`` (inf if none)."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    tgt = np.asarray(targets, np.float64).reshape(-1, 3)
    if len(tgt) == 0:
        return np.full(len(pts), np.inf)
    return cKDTree(tgt).query(pts, workers=-1)[0]
