"""``ganhead eval fit``: the paper's scan-fitting comparison (its Table 2) on a folder of scans.

Per scan of a dataset folder (either layout of `pipeline.data.scans.list_dataset`):

1. **The scan** is read *without* its FLAME parameters (``load_scan(mesh, None)``), so both
   columns start from the scan alone and a synthetic scan's true parameters are never used. Its
   frame, the *scan model frame*, is what ingest normalises an unfitted scan to: metres, Y up, face
   towards +Z (unit detected from the size, bbox centred in x and z).
2. **(a) FLAME-layout head model alone** (`pipeline.data.fit_flame.fit_points` on
   ``flame_samples`` area-uniform samples, ``flame_iterations`` steps): β, ψ, θ, scale s and
   translation t; its surface is ``s · v(β, ψ, θ) + t`` (skin and eyeballs). The head model has no
   appearance model, so its colour is the per-vertex colour fitted to the scan: each vertex gets
   the mean colour of the scan's colour samples (`COLOR_SAMPLES`, seed `COLOR_SEED`) whose nearest
   fitted vertex it is (a vertex no sample chose takes its nearest sample's colour), i.e. the
   least-squares per-vertex albedo.
3. **(b) GANHead** (a trained checkpoint): the scan is mapped into the fit's metric frame
   ``(p − t) / s``, prepared like training data (`pipeline.data.prepare.prepare_scan`, ``fit_points``
   samples per set) with fit (a) as its FLAME parameters, and fitted by paper eq. 16
   (`pipeline.model.fitting.fit_scan`: codes start from the checkpoint's mean code, β, θ, ψ are
   refined). The canonical surface is the one fit mode's assets are made from (the extract stage's
   MISE + marching cubes at ``resolution``, parts composed), deformed into the fitted pose and
   expression by the model's learned forward skinning and mapped back by s, t. Three rows share the
   fit: ``ganhead``, fit mode's asset at its defaults (the surface laid onto the scan,
   ``fit.surface: scan``, and the scan's colours projected onto it, ``fit.albedo: scan``);
   ``ganhead_raw``, the model's surface with the scan's colours; ``ganhead_t``, the paper's (the
   model's surface and T's own colour).
4. **Face region**: the head model's ``face_mask`` (plus its eyeballs) transferred to the scan by
   nearest vertex of the posed fit (a): a scan vertex is in the face region when its nearest fitted
   vertex is and lies within `FACE_GATE_M` (1 cm, model metres, times s) of it, so hair over the
   forehead, the neck and the shoulders never count. Both columns use the same region.
5. **Metrics** (`pipeline.geometry.metrics.compare_regions`, docs/data.md §7): normalised by the
   scan's bbox, cropped 0.02 above its bust cut, ``points`` samples per surface (seeds 0 and 1),
   Chamfer ×10², F-score at 0.05 and 0.01, colour distance, for the full avatar and the face region.

Written to ``REPORT_DIR``:

- ``report.json`` (schema ``schemas/eval_report.schema.json``): ``{"scans": [{"id", "full":
  {"flame": M, "ganhead": M, "ganhead_raw": M, "ganhead_t": M}, "face": {...}, "details", "files",
  "seconds"}], "mean": {"full", "face", "scans", "scans_per_method"}, "skipped", "settings",
  "checkpoint", "head_model", "machine", ...}`` with
  ``M = {"chamfer_x100", "fscore_005", "fscore_001", "color"}`` (the GANHead rows are null with
  ``--flame-only`` or when its fit failed; a value is null when undefined, e.g. colour without colours);
- ``table.md``: the means laid out like the paper's Table 2 (methods in rows; full-avatar and
  face-region column groups), then one row per scan and method, and the definitions;
- ``<id>/compare.png``: scan, FLAME fit, GANHead fit in colour, the face region, and error maps
  (distance to the other surface, normalised units, blue 0 → red ≥ 0.05);
- ``<id>/{flame,ganhead,ganhead_raw,ganhead_t}_fit.ply``: the fitted surfaces with vertex colours in the
  scan file's own frame and units (`pipeline.data.scans.Normalization.to_scan`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.atomic import atomic_write_text
from pipeline.data.scans import FlameParams, Scan, ScanEntry, ScanError
from pipeline.geometry.metrics import (
    SUMMARY_KEYS,
    ColoredMesh,
    GtNormalization,
    Metrics,
    RegionMetrics,
    compare_regions,
    distances_to,
    normalize_by_gt,
    sample_with_colors,
)
from pipeline.model.fitting import FitConfig
from pipeline.model.head_model import HeadModel
from pipeline.stages.extract import ExtractSettings, extract_canonical

if TYPE_CHECKING:
    from pipeline.data.fit_flame import FitResult as FlameFit
    from pipeline.model.checkpoint import TrainedModel
    from pipeline.render.camera import Camera

REPORT_NAME = "report.json"
TABLE_NAME = "table.md"
FACE_GATE_M = 0.01  # metres of the head model: a scan vertex farther from the fitted skin is not face
COLOR_SAMPLES = 50_000  # scan colour samples for the FLAME column's per-vertex colours
COLOR_SEED = 2  # differs from the metric seeds (0 GT, 1 prediction)
ERROR_MAP_POINTS = 30_000  # samples of the other surface behind an error map
ERROR_MAP_MAX = 0.05  # normalised units shown as full red (the F-score threshold)
METHODS = ("flame", "ganhead", "ganhead_raw", "ganhead_t")
GANHEAD_ROWS = METHODS[1:]
METHOD_NAMES = {
    "flame": "FLAME-layout head model (fit alone)",
    "ganhead": "GANHead (eq. 16 fit), wrapped onto the scan, scan albedo (fit mode's asset)",
    "ganhead_raw": "GANHead (eq. 16 fit), the model's surface, scan albedo (fit.surface: model)",
    "ganhead_t": "GANHead (eq. 16 fit), the model's surface and T's colour (the paper's)",
}
DEFORM_CHUNK = 65_536


@dataclass(frozen=True)
class FitEvalSettings:
    """What an evaluation run depends on.

    Attributes:
        points: metric samples drawn per surface (100k as in the reference; CI may use 10k).
        flame_iterations: Adam steps of the FLAME-layout fit (a).
        flame_samples: scan samples the FLAME-layout fit uses.
        fit_points: prepared samples per set for the GANHead fit (b).
        fit: the GANHead fitting settings (steps, batch sizes, learning rates).
        resolution: the final MISE grid per axis of GANHead's extracted surface (the assets' default).
        face_gate_m: the face region's distance gate, head-model metres.
        picture_size: pixels per tile of ``compare.png``.
        limit: evaluate at most this many scans (dataset order); None = all.
        seed: seed of the prepared samples.
    """

    points: int = 100_000
    flame_iterations: int = 400
    flame_samples: int = 20_000
    fit_points: int = 20_000
    fit: FitConfig = field(default_factory=FitConfig)
    resolution: int = ExtractSettings.model_fields["resolution"].default
    face_gate_m: float = FACE_GATE_M
    picture_size: int = 256
    limit: int | None = None
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["fit"] = dataclasses.asdict(self.fit)
        return out


# ------------------------------------------------------------------------------------------ pieces


@dataclass
class FittedSurface:
    """A fitted surface in the scan model frame.

    Attributes:
        vertices: (V, 3) float64, scan model frame (metres, Y up, face +Z).
        faces: (F, 3) int64.
        colors: (V, 3) uint8 sRGB vertex colours.
        info: facts about the fit (losses, parameters, timings), JSON-ready.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def mesh(self) -> ColoredMesh:
        """The surface as a `ColoredMesh` (scan model frame)."""
        return ColoredMesh(self.vertices, self.faces, vertex_colors=self.colors)


def scan_mesh(scan: Scan) -> ColoredMesh:
    """The scan as a `ColoredMesh` (scan model frame, its texture or vertex colours)."""
    return ColoredMesh(scan.vertices, scan.faces, scan.vertex_colors, scan.uvs, scan.uv_faces, scan.texture)


def posed_head(head: HeadModel, betas: np.ndarray, expression: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(V, 3) float64 vertices v(β, ψ, θ) of the head model, its metres.

    Args:
        head: the head model.
        betas: (100,) float β.
        expression: (50,) float ψ.
        pose: (15,) float θ, axis-angle radians.
    """
    import torch

    from pipeline.model.flame import FlameLayer

    layer = FlameLayer(head).double()
    with torch.no_grad():
        out = layer(
            torch.from_numpy(np.asarray(betas, np.float64))[None],
            torch.from_numpy(np.asarray(expression, np.float64))[None],
            torch.from_numpy(np.asarray(pose, np.float64))[None],
        )
    return out.vertices[0].numpy()


def face_mask_from_fit(
    scan_vertices: np.ndarray, fit_vertices: np.ndarray, head: HeadModel, gate: float
) -> np.ndarray | None:
    """The head model's face region transferred to a scan by nearest fitted vertex.

    Args:
        scan_vertices: (V_s, 3) float scan vertices, scan model frame.
        fit_vertices: (V, 3) float the head model's posed vertices in the same frame.
        head: the head model (its ``face_mask`` and ``part_ids``: the eyeballs count as face).
        gate: the largest distance to the nearest fitted vertex, same units.

    Returns:
        (V_s,) bool, or None when the head model has no face mask.
    """
    if head.face_mask is None:
        return None
    face = np.asarray(head.face_mask, bool).copy()
    if head.part_ids is not None:
        face |= np.asarray(head.part_ids) != 0  # the eyeballs: visible, and part of every face scan
    dist, nearest = _tree_query(fit_vertices, scan_vertices)
    return face[nearest] & (dist < gate)


def _tree_query(targets: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import cKDTree

    dist, idx = cKDTree(np.asarray(targets, np.float64)).query(np.asarray(points, np.float64), workers=-1)
    return dist, idx.astype(np.int64)


def fitted_vertex_colors(vertices: np.ndarray, sample_points: np.ndarray, sample_colors: np.ndarray) -> np.ndarray:
    """Per-vertex colours fitted to coloured surface samples (least squares per vertex).

    Args:
        vertices: (V, 3) float mesh vertices.
        sample_points: (N, 3) float samples of the target surface, same frame.
        sample_colors: (N, 3) float RGB in [0, 1] at the samples.

    Returns:
        (V, 3) uint8: the mean colour of the samples whose nearest vertex it is; a vertex that no
        sample chose takes the colour of its nearest sample.
    """
    _, owner = _tree_query(vertices, sample_points)
    count = np.bincount(owner, minlength=len(vertices)).astype(np.float64)
    total = np.stack([np.bincount(owner, sample_colors[:, c], minlength=len(vertices)) for c in range(3)], axis=1)
    rgb = total / np.maximum(count, 1.0)[:, None]
    lonely = count == 0
    if lonely.any():
        _, near = _tree_query(sample_points, vertices[lonely])
        rgb[lonely] = sample_colors[near]
    return np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)


def fit_flame_surface(scan: Scan, head: HeadModel, settings: FitEvalSettings) -> tuple[FittedSurface, FlameFit]:
    """Column (a): the FLAME-layout head model fitted alone, with per-vertex colours fitted to the scan.

    Returns:
        (the surface in the scan model frame, the `pipeline.data.fit_flame.FitResult`).
    """
    from pipeline.data.fit_flame import fit_points, sample_surface

    t0 = time.perf_counter()
    pts, nrm = sample_surface(scan.vertices, scan.faces, settings.flame_samples, seed=settings.seed)
    res = fit_points(head, pts, nrm, settings.flame_iterations)
    verts = res.scale * posed_head(head, res.betas, res.expression, res.pose) + res.transl.astype(np.float64)
    gt = scan_mesh(scan)
    if gt.has_color:
        samples = sample_with_colors(gt, COLOR_SAMPLES, COLOR_SEED)
        colors = fitted_vertex_colors(verts, samples.points, samples.colors)
    else:
        colors = np.full((len(verts), 3), 200, np.uint8)
    info = {
        "scale": round(float(res.scale), 6),
        "transl": [round(float(x), 6) for x in res.transl],
        "face_mm": _round(res.face_mm),
        "scan_mm": _round(res.scan_mm),
        "init": res.init,
        "iterations": res.iterations,
        "seconds": round(time.perf_counter() - t0, 3),
    }
    return FittedSurface(verts, np.asarray(head.faces, np.int64), colors, info), res


def fit_ganhead_surface(
    scan: Scan, flame_fit: FlameFit, head: HeadModel, trained: TrainedModel, settings: FitEvalSettings
) -> dict[str, FittedSurface]:
    """Column (b): GANHead fitted to the scan (paper eq. 16), starting from the FLAME-layout fit.

    The codes are fitted once; the canonical surface is the extract stage's (`extract_canonical`,
    MISE at ``settings.resolution``, parts composed), deformed into the fitted pose and expression
    by the model's learned skinning. Three rows share the fit
    (`pipeline.build.scan_likeness.fitted_likeness`, as fit mode builds its asset):

    - ``"ganhead"``: fit mode's asset at its defaults: the surface laid onto the scan
      (``fit.surface: scan``) and the scan's colours (``fit.albedo: scan``);
    - ``"ganhead_raw"``: the model's surface as extracted (``fit.surface: model``), the scan's colours;
    - ``"ganhead_t"``: the paper's: the model's surface and T's colour (``fit.surface`` and
      ``fit.albedo: model``).

    Args:
        scan: the scan, scan model frame.
        flame_fit: the `pipeline.data.fit_flame.FitResult` of column (a), same frame.
        head: the head model the checkpoint was trained with.
        trained: the checkpoint.
        settings: the run's settings.

    Raises:
        ScanError: the scan has no colour to prepare samples from.
        WorkFailed: the fitted occupancy field has no surface.
    """
    import torch

    from pipeline.build.fields import ganhead_fields
    from pipeline.build.scan_albedo import scan_samples
    from pipeline.build.scan_likeness import FittedPose, fitted_likeness
    from pipeline.data.prepare import HeadFit, PrepareSettings, prepare_scan
    from pipeline.errors import WorkFailed
    from pipeline.model.fitting import fit_scan, fit_target_from_arrays
    from pipeline.model.sampling import mean_codes

    t0 = time.perf_counter()
    model = trained.model
    s, t = float(flame_fit.scale), flame_fit.transl.astype(np.float64)
    params = FlameParams(flame_fit.betas, flame_fit.expression, flame_fit.pose)
    metric = dataclasses.replace(scan, vertices=(scan.vertices - t) / s, flame=params)
    arrays = prepare_scan(metric, HeadFit(head), PrepareSettings(points=settings.fit_points, seed=settings.seed))
    target = fit_target_from_arrays({k: np.asarray(v) for k, v in arrays.items()}, model.frame, str(scan.source))
    result = fit_scan(model, target, mean_codes(trained.code_stats), settings.fit)
    fit_s = time.perf_counter() - t0
    betas = result.betas[0].numpy().astype(np.float64)
    pose = FittedPose(betas, result.expression[0].numpy(), result.pose[0].numpy())
    codes = result.codes
    subject = model.subject(result.betas, result.expression, result.pose)
    with torch.no_grad():
        fields = ganhead_fields(
            model, codes.z_shape[0].numpy(), codes.z_detail[0].numpy(), codes.z_color[0].numpy(), betas, DEFORM_CHUNK
        )
        start = min(ExtractSettings().mise_start, settings.resolution)
        extract = ExtractSettings(resolution=settings.resolution, mise_start=start)
        surface = extract_canonical(fields, extract, DEFORM_CHUNK)
        if surface.faces.shape[0] == 0:
            raise WorkFailed("ganhead eval fit: the fitted occupancy has no surface inside the extraction grid")
        samples = scan_samples(metric, seed=settings.seed)
        t1 = time.perf_counter()
        wrapped = fitted_likeness(model, pose, surface, fields, samples, wrap=True, albedo=True)
        wrap_s = time.perf_counter() - t1
        raw = fitted_likeness(model, pose, surface, fields, samples, wrap=False, albedo=True)

        def posed(points: np.ndarray) -> np.ndarray:
            x_c = torch.from_numpy(np.ascontiguousarray(points, np.float32))
            chunks = [model.deformer.deform(x_c[None, k : k + DEFORM_CHUNK], subject)[0]
                      for k in range(0, len(x_c), DEFORM_CHUNK)]  # fmt: skip
            return s * model.frame.to_metres(torch.cat(chunks).numpy().astype(np.float64)) + t

        out: dict[str, FittedSurface] = {}
        info = {
            "before": {k: _round(v) for k, v in result.before.items()},
            "after": {k: _round(v) for k, v in result.after.items()},
            "resolution": settings.resolution,
            "parts": list(surface.part_names),
        }
        for keys, likeness in ((("ganhead",), wrapped), (("ganhead_raw", "ganhead_t"), raw)):
            verts, faces, keep = _finite_part(posed(likeness.surface.points), likeness.surface.faces)
            facts = {**info, **likeness.facts, "vertices": int(len(verts))}
            for key in keys:
                rgb = likeness.model_color if key == "ganhead_t" else likeness.color
                albedo = np.round(np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)[keep]
                out[key] = FittedSurface(
                    verts, faces, albedo, {**facts, "albedo": "model"} if key == "ganhead_t" else facts
                )
    for fit in out.values():
        fit.info["seconds"] = {
            "fit": round(fit_s, 3),
            "wrap": round(wrap_s, 3),
            "total": round(time.perf_counter() - t0, 3),
        }
    return out


def _finite_part(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop non-finite vertices and the faces that use them; returns vertices, faces, kept mask."""
    ok = np.isfinite(vertices).all(axis=1)
    if ok.all():
        return vertices, np.asarray(faces, np.int64), ok
    remap = np.cumsum(ok) - 1
    keep = ok[faces].all(axis=1)
    return vertices[ok], remap[faces[keep]].astype(np.int64), ok


def _round(value: Any, digits: int = 6) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return round(v, digits) if math.isfinite(v) else None


# ------------------------------------------------------------------------------------------ pictures


_RAMP = np.array([[0.13, 0.25, 0.85], [0.1, 0.75, 0.85], [0.3, 0.85, 0.3], [0.95, 0.85, 0.2], [0.85, 0.15, 0.1]])


def error_colors(distance: np.ndarray, vmax: float = ERROR_MAP_MAX, valid: np.ndarray | None = None) -> np.ndarray:
    """(N,) distances → (N, 3) uint8 sRGB: blue (0), cyan, green, yellow, red (≥ ``vmax``); grey where not ``valid``."""
    x = np.clip(np.nan_to_num(np.asarray(distance, np.float64), nan=vmax, posinf=vmax) / vmax, 0.0, 1.0)
    pos = x * (len(_RAMP) - 1)
    lo = np.minimum(np.floor(pos).astype(np.int64), len(_RAMP) - 2)
    frac = (pos - lo)[:, None]
    rgb = _RAMP[lo] * (1 - frac) + _RAMP[lo + 1] * frac
    if valid is not None:
        rgb[~np.asarray(valid, bool)] = 0.55
    return np.round(rgb * 255).astype(np.uint8)


def _error_tile(
    mesh: ColoredMesh, other: ColoredMesh, norm: GtNormalization, plane: float, camera: Camera, size: int
) -> tuple[np.ndarray, float]:
    """Render ``mesh`` coloured by its vertices' distance to ``other`` (normalised units, error map).

    Returns:
        ((size, size, 3) uint8 image, mean distance of the vertices above the crop ``plane``).
    """
    from pipeline.render.raster import render_mesh

    v = norm.apply(mesh.vertices)
    samples = sample_with_colors(other, ERROR_MAP_POINTS, 1, plane, vertices=norm.apply(other.vertices))
    dist = distances_to(v, samples.points)
    above = v[:, 1] > plane
    colors = error_colors(dist, valid=above)
    mean = float(dist[above].mean()) if above.any() and np.isfinite(dist[above]).all() else math.nan
    img = render_mesh(mesh.vertices, mesh.faces, vertex_colors=colors, camera=camera, size=(size, size))
    return img, mean


def compare_picture(
    scan: ColoredMesh,
    face_mask: np.ndarray | None,
    fits: dict[str, FittedSurface | None],
    size: int,
    title: str,
) -> np.ndarray:
    """The side-by-side picture of one scan: (H, W, 3) uint8.

    Row 1: scan, FLAME fit, the three GANHead rows (wrapped with the scan's albedo, the model's
    surface with the scan's albedo, with T's colour), the face region on the scan. Row 2, for the
    FLAME fit, the wrapped and the model's surface: the scan coloured by its distance to the fit,
    and the fit coloured by its distance to the scan (normalised units, blue 0 → red ≥ 0.05; grey
    below the crop plane). A missing fit leaves a blank tile.
    """
    from pipeline.geometry.metrics import crop_plane
    from pipeline.render.camera import frame_head
    from pipeline.render.raster import render_mesh
    from pipeline.render.sheet import contact_sheet

    camera = frame_head(scan.vertices, yaw_deg=25.0)
    norm = normalize_by_gt(scan.vertices)
    plane = crop_plane(norm.apply(scan.vertices))
    blank = np.full((size, size, 3), 96, np.uint8)

    def render(mesh: ColoredMesh, colors: np.ndarray | None = None) -> np.ndarray:
        if colors is None and mesh.texture is not None and mesh.uvs is not None:
            return render_mesh(mesh.vertices, mesh.faces, uvs=mesh.uvs, uv_faces=mesh.uv_faces, texture=mesh.texture,
                               camera=camera, size=(size, size))  # fmt: skip
        col = colors if colors is not None else mesh.vertex_colors
        return render_mesh(mesh.vertices, mesh.faces, vertex_colors=col, camera=camera, size=(size, size))

    top = [render(scan)]
    labels = ["scan"]
    for key in METHODS:
        fit = fits.get(key)
        top.append(render(fit.mesh()) if fit is not None else blank)
        labels.append(f"{key} fit" if fit is not None else f"{key}: not run")
    if face_mask is not None:
        tint = np.where(face_mask[:, None], np.array([235, 120, 60], np.uint8), np.array([170, 170, 175], np.uint8))
        top.append(render(scan, tint))
        labels.append("face region")
    else:
        top.append(blank)
        labels.append("no face region")
    bottom = []
    pairs = [(key, side) for key in ("flame", "ganhead", "ganhead_raw") for side in (True, False)]
    for key, scan_side in pairs:  # ganhead_t shares ganhead_raw's geometry: its error maps are the same
        fit = fits.get(key)
        if fit is None:
            bottom.append(blank)
            labels.append(f"{key}: not run")
            continue
        mesh, other = (scan, fit.mesh()) if scan_side else (fit.mesh(), scan)
        img, mean = _error_tile(mesh, other, norm, plane, camera, size)
        bottom.append(img)
        what = f"scan to {key}" if scan_side else f"{key} to scan"
        labels.append(f"{what}: mean {mean:.4f}")
    return contact_sheet(top + bottom, labels, columns=len(top), title=title)


# ------------------------------------------------------------------------------------------ one scan


@dataclass
class ScanResult:
    """What `evaluate_scan` produced for one scan.

    Attributes:
        id: scan id.
        metrics: per method, its `RegionMetrics` (None when the method did not run or failed).
        errors: per method, why it failed ("" when it ran).
        record: the scan's entry of ``report.json``.
    """

    id: str
    metrics: dict[str, RegionMetrics | None]
    errors: dict[str, str]
    record: dict[str, Any]


def _summary(m: Metrics | None) -> dict[str, float | None] | None:
    return None if m is None else m.summary()


def evaluate_scan(
    entry: ScanEntry,
    out: Path,
    head: HeadModel,
    trained: TrainedModel | None,
    settings: FitEvalSettings,
) -> ScanResult:
    """Fit both columns to one scan, measure them and write its picture and PLYs under ``out/<id>/``.

    Raises:
        ScanError: the scan cannot be read.
    """
    from pipeline.data.scans import load_scan
    from pipeline.errors import WorkFailed
    from pipeline.model.extract_quick import write_ply
    from pipeline.render.sheet import save_png

    # both columns start from the scan alone: read it as an unfitted scan, without its parameters
    scan = load_scan(entry.mesh_path, None, scan_id=entry.id, layout=entry.layout, root=entry.root)
    folder = out / entry.id
    folder.mkdir(parents=True, exist_ok=True)
    gt = scan_mesh(scan)
    fits: dict[str, FittedSurface | None] = {}
    errors: dict[str, str] = {}
    flame_surface, flame_fit = fit_flame_surface(scan, head, settings)
    fits["flame"] = flame_surface
    face_mask = face_mask_from_fit(scan.vertices, flame_surface.vertices, head, settings.face_gate_m * flame_fit.scale)
    if trained is not None:
        try:
            fits.update(fit_ganhead_surface(scan, flame_fit, head, trained, settings))
        except (ScanError, WorkFailed) as err:
            errors["ganhead"] = err.line if isinstance(err, ScanError) else err.message
            fits.update(dict.fromkeys(GANHEAD_ROWS))
    else:
        fits.update(dict.fromkeys(GANHEAD_ROWS))
        errors["ganhead"] = "not run (--flame-only)"
    metrics: dict[str, RegionMetrics | None] = {}
    files: dict[str, str] = {}
    t0 = time.perf_counter()
    for key in METHODS:
        fit = fits.get(key)
        if fit is None:
            metrics[key] = None
            continue
        metrics[key] = compare_regions(gt, fit.mesh(), settings.points, face_mask)
        ply = write_ply(folder / f"{key}_fit.ply", scan.normalization.to_scan(fit.vertices), fit.faces, fit.colors)
        files[f"{key}_fit"] = ply.relative_to(out).as_posix()
    metric_s = time.perf_counter() - t0
    picture = compare_picture(gt, face_mask, fits, settings.picture_size, title=f"{entry.id}: scan, fits, errors")
    files["compare"] = save_png(folder / "compare.png", picture).relative_to(out).as_posix()
    record = {
        "id": entry.id,
        "full": {k: _summary(m.full if m else None) for k, m in metrics.items()},
        "face": {k: _summary(m.face if m else None) for k, m in metrics.items()},
        "details": {
            k: None if m is None else {"full": m.full.to_dict(), "face": None if m.face is None else m.face.to_dict()}
            for k, m in metrics.items()
        },
        "fits": {k: (f.info if f is not None else None) for k, f in fits.items()},
        "errors": {k: v for k, v in errors.items() if v},
        "face_region": {
            "scan_vertices": int(face_mask.sum()) if face_mask is not None else 0,
            "rule": f"head-model face_mask + eyeballs, nearest fitted vertex within {settings.face_gate_m * 100:g} cm",
        },
        "scan": {
            "mesh": entry.mesh_path.name,
            "vertices": int(len(scan.vertices)),
            "faces": int(len(scan.faces)),
            "normalization": scan.normalization.to_dict(),
        },
        "files": files,
        "seconds": {"metrics": round(metric_s, 3)},
    }
    return ScanResult(entry.id, metrics, errors, record)


# ------------------------------------------------------------------------------------------ the run


def mean_metrics(values: list[dict[str, float | None] | None]) -> dict[str, float | None] | None:
    """Mean of ``M`` dicts per key over the scans that have it (None when no scan has it)."""
    present = [v for v in values if v is not None]
    if not present:
        return None
    out: dict[str, float | None] = {}
    for key in SUMMARY_KEYS:
        xs = [v[key] for v in present if v.get(key) is not None]
        out[key] = round(float(np.mean(xs)), 6) if xs else None
    return out


def machine_facts() -> dict[str, Any]:
    """The machine a report was made on (for the README's Results)."""
    import torch

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


@dataclass
class FitEvalReport:
    """Result of `evaluate_fits`.

    Attributes:
        out: the report folder.
        document: the contents of ``report.json``.
        failed: one line per scan or column that could not be evaluated.
    """

    out: Path
    document: dict[str, Any]
    failed: list[str]


def evaluate_fits(
    scans_dir: str | Path,
    out: str | Path,
    head: HeadModel,
    trained: TrainedModel | None,
    settings: FitEvalSettings = FitEvalSettings(),
    on_scan: Callable[[ScanResult], None] | None = None,
) -> FitEvalReport:
    """Evaluate every scan of a dataset folder (up to ``settings.limit``) and write the report files.

    Args:
        scans_dir: dataset folder (ours or the FaceVerse layout).
        out: the report folder (created).
        head: the FLAME-layout head model (the checkpoint's, when there is one).
        trained: the GANHead checkpoint, or None for the FLAME column alone.
        settings: sample counts, steps, resolution.
        on_scan: called with each finished scan.

    Raises:
        UserError: the dataset folder does not exist or its index.csv is unreadable.
    """
    from pipeline.data.scans import list_dataset

    scans_dir, out = Path(scans_dir), Path(out)
    listing = list_dataset(scans_dir)
    out.mkdir(parents=True, exist_ok=True)
    entries = listing.entries if settings.limit is None else listing.entries[: settings.limit]
    skipped = [s.to_dict() for s in listing.skipped]
    failed = [s.line for s in listing.skipped]
    records: list[dict[str, Any]] = []
    t_run = time.perf_counter()
    for entry in entries:
        t0 = time.perf_counter()
        try:
            result = evaluate_scan(entry, out, head, trained, settings)
        except ScanError as err:
            skipped.append({"id": entry.id, "path": err.path, "field": err.field, "reason": err.what, "line": err.line})
            failed.append(err.line)
            continue
        result.record["seconds"]["total"] = round(time.perf_counter() - t0, 3)
        records.append(result.record)
        for key, why in result.errors.items():
            if trained is not None:
                failed.append(f"{entry.id}: {key}: {why}")
        if on_scan is not None:
            on_scan(result)
    doc: dict[str, Any] = {
        "command": "ganhead eval fit",
        "scans_dir": str(scans_dir),
        "checkpoint": None
        if trained is None
        else {"path": str(trained.path), "stage": trained.stage, "step": trained.step},  # fmt: skip
        "head_model": {"source": Path(head.source.split(" ")[0]).name if head.source else "", "sha256": head.sha256},
        "settings": settings.to_dict(),
        "metric": {
            "normalization": "both meshes: (x - c) / s, c and s the GT scan's bbox centre and longest side",
            "crop": "keep y > GT bust cut + 0.02 (normalised units)",
            "sampling": "trimesh.sample.sample_surface, seed 0 GT, 1 prediction, barycentric raw RGB in [0, 1]",
            "chamfer_x100": "100 * 0.5 * (mean_p min_s |p - s| + mean_s min_p |s - p|), L2 not squared",
            "fscore_005": "F-score (%) at tau = 0.05 normalised units",
            "fscore_001": "F-score (%) at tau = 0.01",
            "color": "0.5 * (mean_p |c_P - c_S(nn)|_1 / 3 + mean_s |c_S - c_P(nn)|_1 / 3) over all pairs, RGB [0, 1]",
            "face": "GT samples whose dominant corner is in the face region; predicted samples whose nearest GT "
            "sample is; nearest neighbours searched in the whole other set",
        },
        "machine": machine_facts(),
        "seconds": round(time.perf_counter() - t_run, 3),
        "scans": records,
        "skipped": skipped,
        "mean": {
            region: {m: mean_metrics([r[region].get(m) for r in records]) for m in METHODS}
            for region in ("full", "face")
        }
        | {
            "scans": len(records),
            "scans_per_method": {m: sum(r["full"].get(m) is not None for r in records) for m in METHODS},
        },
    }
    atomic_write_text(out / REPORT_NAME, json.dumps(doc, indent=1) + "\n")
    atomic_write_text(out / TABLE_NAME, markdown_table(doc))
    return FitEvalReport(out, doc, failed)


# ------------------------------------------------------------------------------------------ table


_COLUMNS = (
    ("chamfer_x100", "Chamfer ×10² ↓", 3),
    ("fscore_005", "F@0.05 ↑", 1),
    ("fscore_001", "F@0.01 ↑", 1),
    ("color", "Colour ↓", 4),
)


def _cells(m: dict[str, float | None] | None) -> list[str]:
    if m is None:
        return ["n/a"] * len(_COLUMNS)
    return ["n/a" if m.get(k) is None else f"{m[k]:.{digits}f}" for k, _, digits in _COLUMNS]


def markdown_table(doc: dict[str, Any]) -> str:
    """``table.md`` of a ``report.json`` document: the means like the paper's Table 2, then per scan."""
    head = [f"Full: {name}" for _, name, _ in _COLUMNS] + [f"Face: {name}" for _, name, _ in _COLUMNS]
    sep = "|" + "---|" + "---:|" * len(head)
    mean = doc["mean"]
    n = mean["scans"]
    settings = doc["settings"]
    ckpt = doc.get("checkpoint")
    lines = [
        f"## Scan fitting: mean over {n} scan{'s' if n != 1 else ''} (`ganhead eval fit`)",
        "",
        "| Method | " + " | ".join(head) + " |",
        sep,
    ]
    for key in METHODS:
        lines.append(
            f"| {METHOD_NAMES[key]} | " + " | ".join(_cells(mean["full"][key]) + _cells(mean["face"][key])) + " |"
        )
    lines += ["", "### Per scan", "", "| Scan | Method | " + " | ".join(head) + " |", "|---" + sep]
    for rec in doc["scans"]:
        for key in METHODS:
            cells = _cells(rec["full"].get(key)) + _cells(rec["face"].get(key))
            lines.append(f"| {rec['id']} | {key} | " + " | ".join(cells) + " |")
    machine = doc["machine"]
    lines += [
        "",
        f"Scans: `{doc['scans_dir']}`; checkpoint: "
        + (f"`{ckpt['path']}` (stage {ckpt['stage']}, step {ckpt['step']})" if ckpt else "none (`--flame-only`)")
        + f"; head model sha256 `{doc['head_model']['sha256'][:12]}`.",
        f"Machine: {machine['platform']}, {machine['cpu_count']} CPUs, torch {machine['torch']} "
        f"({machine['torch_threads']} threads); {doc['seconds']:.0f} s in all.",
        f"Settings: {settings['points']} samples per surface, FLAME fit {settings['flame_iterations']} steps, "
        f"GANHead fit {settings['fit']['steps_geometry']} + {settings['fit']['steps_appearance']} steps, "
        f"mesh grid {settings['resolution']}³.",
        "",
        "Definitions (docs/data.md §7): both meshes are normalised by the scan's bbox "
        "(centre, longest side = 1) and cropped 0.02 above the scan's bust cut. Chamfer: ½ (mean P→S + mean S→P) "
        "of L2 nearest-neighbour distances, ×10². F@τ: F-score (%) with precision/recall at τ = 0.05 and 0.01 "
        "normalised units. Colour: mean absolute RGB error per channel in [0, 1] between nearest neighbours, both "
        "ways, over all pairs. Face: the head model's face region (and eyeballs) transferred to the scan by "
        "nearest vertex of the FLAME-layout fit, within 1 cm of it. The FLAME-layout model has no appearance "
        "model: its colour is the per-vertex colour fitted to the scan. n/a: not run, or undefined.",
    ]
    if doc.get("skipped"):
        lines += ["", "Skipped: " + "; ".join(s["line"] for s in doc["skipped"])]
    return "\n".join(lines) + "\n"
