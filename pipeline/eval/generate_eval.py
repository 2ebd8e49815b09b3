"""``ganhead eval generate``: diversity, coverage of a held-out set, and animation checks of samples.

``count`` avatars are sampled from a trained checkpoint (`pipeline.model.sampling.sample_codes`,
seed ``seed``, ``truncation``) and extracted in the neutral canonical space
(`pipeline.model.extract_quick.extract_quick`, β = 0, canonical pose: jaw 0.2 rad, ψ = 0), in the
head model's metres. Every distance below uses `pipeline.geometry.metrics` (docs/data.md §7: GT-bbox
normalisation, crop 0.02 above the GT's bust cut, ``points`` samples per surface).

- **Diversity**: over all pairs i < j, the symmetric pair Chamfer ½·(CD(i as GT, j) + CD(j as GT, i))
  ×10² (each direction normalised by its GT); reported as mean, min and max, with F@0.05 and the
  colour distance. With a held-out set, the same statistic over the held-out scans is the reference
  (similar values: as diverse as the data).
- **Coverage** (with ``--heldout DIR``, scans with FLAME parameters): every sample is posed into each
  held-out scan's pose and expression (θ, ψ; β = 0, the samples' own shape) by its learned
  skinning, and compared with the scan as GT; per scan the nearest sample (lowest Chamfer) is
  reported, and the mean over scans (lower: the samples cover the set better). Scans without
  parameters are compared with the canonical samples as they are.
- **Animation checks** per sample, with the FLAME-layout template (β = 0) as the reference:
  - *the mouth opens with the jaw*: the jaw is opened ``jaw_open`` rad beyond the canonical pose;
    ``opening_mm`` is how much farther the lower-lip points move down than the upper-lip points
    (area-uniform samples of the avatar's surface within 1 cm of the template's ``upper_lip`` /
    ``lower_lip`` landmarks in the canonical pose, `LIP_SAMPLES` drawn over the whole surface;
    the template's own vertices for the template). Passes when it reaches half the template's
    own opening.
  - *expressions move the face and not the hair*: ψ ~ N(0, ``expression_scale``²) (seed
    ``expression_seed``) in the canonical pose; mean displacement of the face-region points
    (nearest template vertex in the head model's ``face_mask``, within 1 cm of it) and of the
    hair/scalp points (above the brows, i.e. 2 cm above the eye joints, and either nearest to a
    non-face template vertex or farther than 1.5 cm from the template: the cranium and the hair
    volume). Passes when the face moves at least half as much as the template's face and the hair
    moves at most `HAIR_RATIO_MAX` of the face.

Written to ``REPORT_DIR``: ``generate.json`` (settings, per-sample facts, the three sections and
``passed`` per check), ``generate.md`` (the same as tables) and ``samples.png`` (each sample in the
canonical pose, with the jaw opened, and coloured by its expression displacement: blue 0 → red ≥
the template face's largest displacement).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.atomic import atomic_write_text
from pipeline.config import DEFAULT_SAMPLER, DEFAULT_TRUNCATION
from pipeline.eval.fit_eval import error_colors, machine_facts
from pipeline.geometry.metrics import ColoredMesh, compare_meshes
from pipeline.model.head_model import HeadModel

if TYPE_CHECKING:
    from pipeline.geometry.rig import TemplateSkin
    from pipeline.model.checkpoint import TrainedModel

REPORT_NAME = "generate.json"
TABLE_NAME = "generate.md"
SHEET_NAME = "samples.png"
LIP_GATE_M = 0.01
LIP_SAMPLES = 200_000  # surface samples per avatar drawn for the mouth check (those near the lips are kept)
FACE_GATE_M = 0.01
HAIR_GATE_M = 0.015
BROW_ABOVE_EYES_M = 0.02
OPENING_RATIO_MIN = 0.5  # of the template's lip opening
FACE_RATIO_MIN = 0.5  # of the template's face displacement
HAIR_RATIO_MAX = 0.2  # hair displacement / face displacement
DEFORM_CHUNK = 65_536


@dataclass(frozen=True)
class GenerateSettings:
    """What a generation evaluation depends on.

    Attributes:
        count: avatars to sample.
        seed: sampling seed (avatar i of seed S is the same whatever ``count`` is).
        truncation: diversity factor on the codes' spread.
        sampler: `pipeline.model.sampling.SAMPLERS` (avatar i is avatar i of ``ganhead run`` with this seed).
        points: metric samples per surface.
        resolution: grid samples per axis of the extracted meshes.
        jaw_open: radians the jaw opens beyond the canonical pose in the mouth check.
        expression_scale: std of the ψ of the expression check.
        expression_seed: seed of that ψ.
        picture_size: pixels per tile of ``samples.png``.
        mouth_weights: the skin weights posed (``rig.mouth_weights``): ``template`` (C's blended
            towards the template's near its mouth, what the assets get) or ``learned`` (C's, the paper's).
    """

    count: int = 8
    seed: int = 0
    truncation: float = DEFAULT_TRUNCATION
    sampler: str = DEFAULT_SAMPLER
    points: int = 100_000
    resolution: int = 80
    jaw_open: float = 0.3
    expression_scale: float = 2.0
    expression_seed: int = 0
    picture_size: int = 192
    mouth_weights: str = "template"


@dataclass
class Sample:
    """One sampled avatar.

    Attributes:
        id: ``sample_s<seed>_<index>``.
        x_n: (V, 3) float32 neutral canonical vertices, model frame.
        faces: (F, 3) int64.
        colors: (V, 3) uint8 sRGB.
        metres: (V, 3) float64 the vertices in the head model's metres.
        gate: (V,) float64 how much each vertex follows expressions (`GANHead.expression_gate`:
            0 on hair and clothing, 1 on the face; all 1 without a part head).
    """

    id: str
    x_n: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    metres: np.ndarray
    gate: np.ndarray | None = None

    def mesh(self, vertices: np.ndarray | None = None) -> ColoredMesh:
        """The sample as a `ColoredMesh` (metres), optionally at other (V, 3) positions."""
        return ColoredMesh(self.metres if vertices is None else vertices, self.faces, vertex_colors=self.colors)


def draw_samples(trained: TrainedModel, settings: GenerateSettings) -> tuple[list[Sample], list[str]]:
    """Sample and extract ``settings.count`` avatars; also one line per avatar without a surface."""
    from pipeline.errors import WorkFailed
    from pipeline.model.extract_quick import extract_quick
    from pipeline.model.sampling import sample_codes, select

    model = trained.model
    codes = sample_codes(
        trained.code_stats, settings.seed, settings.count, settings.truncation, sampler=settings.sampler
    )
    samples, failed = [], []
    for k in range(settings.count):
        sid = f"sample_s{settings.seed}_{k:03d}"
        try:
            mesh = extract_quick(model, select(codes, k), resolution=settings.resolution)
        except WorkFailed as err:
            failed.append(f"{sid}: {err.message}")
            continue
        metres = np.asarray(model.frame.to_metres(mesh.vertices.astype(np.float64)))
        gate = expression_gate(model, select(codes, k), mesh.vertices)
        samples.append(Sample(sid, mesh.vertices, mesh.faces, mesh.colors, metres, gate))
    return samples, failed


def expression_gate(model: Any, codes: Any, x_n: np.ndarray) -> np.ndarray:
    """(V,) float64 `GANHead.expression_gate` of one sample's (V, 3) neutral points (model frame)."""
    import torch

    x = torch.from_numpy(np.ascontiguousarray(x_n, np.float32))
    with torch.no_grad():
        volume = model.feature_volume(codes.z_shape)
        gates = [
            model.expression_gate(x[None, k : k + DEFORM_CHUNK], volume)[0] for k in range(0, len(x), DEFORM_CHUNK)
        ]
    return torch.cat(gates).numpy().astype(np.float64) if gates else np.zeros(0)


def skin_weights(trained: TrainedModel, x_n: np.ndarray, template: TemplateSkin | None) -> np.ndarray | None:
    """(V, 5) float64 the skin weights an asset gets at (V, 3) neutral points (β = 0, model frame).

    C's weights blended towards the template's near its mouth (`pipeline.geometry.rig.blend_template_weights`,
    what the ``rig`` stage exports with ``rig.mouth_weights: template``); None without a ``template``
    (C's own, the paper's).
    """
    if template is None:
        return None
    import torch

    from pipeline.geometry.rig import blend_template_weights

    model = trained.model
    x = torch.from_numpy(np.ascontiguousarray(x_n, np.float32))
    with torch.no_grad():
        parts = [
            model.bases(x[None, k : k + DEFORM_CHUNK], torch.zeros(1, 100)).weights[0]
            for k in range(0, len(x), DEFORM_CHUNK)
        ]
    learned = torch.cat(parts).double().numpy() if parts else np.zeros((0, 5))
    metres = np.asarray(model.frame.to_metres(np.asarray(x_n, np.float64)))
    return blend_template_weights(metres, learned, template)[0]


def deform(
    trained: TrainedModel,
    x_n: np.ndarray,
    expression: np.ndarray | None,
    pose: np.ndarray | None,
    gate: np.ndarray | None = None,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """Pose neutral canonical points (β = 0) with the model's learned skinning.

    Args:
        trained: the checkpoint.
        x_n: (V, 3) float neutral canonical points, model frame.
        expression: (50,) float ψ, or None (0).
        pose: (15,) float θ radians, or None (the canonical pose).
        gate: (V,) float expression weight per point (`expression_gate`), or None (1). Skinning is
            linear in the rest offset, so scaling the expression's displacement equals scaling E.
        weights: (V, 5) float skin weights replacing C's (`skin_weights`), or None.

    Returns:
        (V, 3) float64 deformed points, model frame.
    """
    if gate is not None and expression is not None and np.any(gate < 1.0):
        still = deform(trained, x_n, None, pose, weights=weights)
        moved = deform(trained, x_n, expression, pose, weights=weights)
        return still + np.asarray(gate, np.float64)[:, None] * (moved - still)
    import torch

    model = trained.model
    betas = torch.zeros(1, 100)
    psi = None if expression is None else torch.from_numpy(np.asarray(expression, np.float32))[None]
    theta = None if pose is None else torch.from_numpy(np.asarray(pose, np.float32))[None]
    x = torch.from_numpy(np.ascontiguousarray(x_n, np.float32))
    with torch.no_grad():
        subject = model.subject(betas, psi, theta)
        w = None if weights is None else torch.from_numpy(np.asarray(weights, np.float64))
        parts = [
            model.deformer.deform(
                x[None, k : k + DEFORM_CHUNK], subject, None if w is None else w[None, k : k + DEFORM_CHUNK]
            )[0]
            for k in range(0, len(x), DEFORM_CHUNK)
        ]
    return torch.cat(parts).numpy().astype(np.float64) if parts else np.zeros((0, 3))


def _stats(values: list[float]) -> dict[str, float | None]:
    xs = [v for v in values if v is not None and math.isfinite(v)]
    if not xs:
        return {"mean": None, "min": None, "max": None}
    return {
        "mean": round(float(np.mean(xs)), 6),
        "min": round(float(np.min(xs)), 6),
        "max": round(float(np.max(xs)), 6),
    }


def pairwise_diversity(meshes: list[ColoredMesh], points: int) -> dict[str, Any]:
    """Mean/min/max of the symmetric pair Chamfer ×10² (and F@0.05, colour) over all pairs of ``meshes``."""
    chamfers, fscores, colors = [], [], []
    for i in range(len(meshes)):
        for j in range(i + 1, len(meshes)):
            a = compare_meshes(meshes[i], meshes[j], points)
            b = compare_meshes(meshes[j], meshes[i], points)
            chamfers.append(0.5 * (a.chamfer_x100 + b.chamfer_x100))
            fscores.append(0.5 * (a.fscore_005 + b.fscore_005))
            colors.append(0.5 * (a.color + b.color))
    return {
        "pairs": len(chamfers),
        "chamfer_x100": _stats(chamfers),
        "fscore_005": _stats(fscores),
        "color": _stats(colors),
    }


def coverage(
    trained: TrainedModel, samples: list[Sample], heldout: Any, points: int
) -> tuple[dict[str, Any], list[ColoredMesh]]:
    """Nearest-sample metrics of every held-out scan (see the module docstring).

    Args:
        trained: the checkpoint.
        samples: the sampled avatars.
        heldout: `pipeline.data.scans.DatasetScan` items of the held-out set (loaded scans or skips).
        points: metric samples per surface.

    Returns:
        (the JSON section, the held-out scans' meshes in the head model's metres).
    """
    from pipeline.eval.fit_eval import scan_mesh

    frame = trained.model.frame
    rows, skipped, gts = [], [], []
    for item in heldout:
        if item.scan is None:
            skipped.append(item.skipped.line)
            continue
        scan = item.scan
        gt = scan_mesh(scan)
        gts.append(gt)
        best: dict[str, Any] | None = None
        for s in samples:
            if scan.flame is not None:
                posed = np.asarray(
                    frame.to_metres(deform(trained, s.x_n, scan.flame.expression, scan.flame.pose, s.gate))
                )
                pred = s.mesh(posed)
            else:
                pred = s.mesh()
            m = compare_meshes(gt, pred, points)
            if best is None or (math.isfinite(m.chamfer_x100) and m.chamfer_x100 < best["chamfer_x100"]):
                best = {"id": scan.id, "nearest_sample": s.id, **m.summary(), "posed": scan.flame is not None}
        if best is not None:
            rows.append(best)
    section = {
        "scans": rows,
        "skipped": skipped,
        "chamfer_x100": _stats([r["chamfer_x100"] for r in rows]),
        "fscore_005": _stats([r["fscore_005"] for r in rows]),
        "color": _stats([r["color"] for r in rows]),
    }
    return section, gts


@dataclass(frozen=True)
class TemplateRegions:
    """The FLAME-layout template (β = 0) in the canonical pose and the regions the checks use (metres).

    Attributes:
        vertices: (V, 3) float64 canonical template vertices, head-model metres.
        face: (V,) bool face-region vertices (skin).
        scalp: (V,) bool skin above the brows outside the face region.
        brow_y: height of the brows, metres.
        upper_lip: (3,) float64 the ``upper_lip`` landmark, or None.
        lower_lip: (3,) float64 the ``lower_lip`` landmark, or None.
    """

    vertices: np.ndarray
    face: np.ndarray
    scalp: np.ndarray
    brow_y: float
    upper_lip: np.ndarray | None
    lower_lip: np.ndarray | None


def template_regions(head: HeadModel) -> TemplateRegions:
    """The canonical template and its face / scalp regions (see the module docstring)."""
    import torch

    from pipeline.eval.fit_eval import posed_head
    from pipeline.model.flame import canonical_pose

    v = posed_head(head, np.zeros(100), np.zeros(50), canonical_pose(1, torch.float64)[0].numpy())
    skin = np.ones(len(v), bool) if head.part_ids is None else np.asarray(head.part_ids) == 0
    face = skin & (np.asarray(head.face_mask, bool) if head.face_mask is not None else np.zeros(len(v), bool))
    eyes = (head.j_regressor.astype(np.float64) @ head.v_template.astype(np.float64))[3:5]
    brow_y = float(eyes[:, 1].mean()) + BROW_ABOVE_EYES_M
    scalp = skin & ~face & (v[:, 1] > brow_y)
    lm = head.landmarks
    return TemplateRegions(
        vertices=v,
        face=face,
        scalp=scalp,
        brow_y=brow_y,
        upper_lip=v[lm["upper_lip"]] if "upper_lip" in lm else None,
        lower_lip=v[lm["lower_lip"]] if "lower_lip" in lm else None,
    )


def avatar_regions(points_m: np.ndarray, regions: TemplateRegions) -> tuple[np.ndarray, np.ndarray]:
    """(face, hair) (V,) bool masks of avatar points (metres, canonical pose), see the module docstring."""
    from scipy.spatial import cKDTree

    dist, nn = cKDTree(regions.vertices).query(points_m, workers=-1)
    face = regions.face[nn] & (dist < FACE_GATE_M)
    hair = (points_m[:, 1] > regions.brow_y) & (~regions.face[nn] | (dist > HAIR_GATE_M)) & ~face
    return face, hair


def _lip_opening_mm(rest_m: np.ndarray, moved_m: np.ndarray, regions: TemplateRegions) -> tuple[float, int, int]:
    """(opening mm, upper-lip points, lower-lip points) between two (V, 3) metre point sets."""
    if regions.upper_lip is None or regions.lower_lip is None:
        return math.nan, 0, 0
    up = np.linalg.norm(rest_m - regions.upper_lip, axis=1) < LIP_GATE_M
    low = np.linalg.norm(rest_m - regions.lower_lip, axis=1) < LIP_GATE_M
    if not up.any() or not low.any():
        return math.nan, int(up.sum()), int(low.sum())
    dy = moved_m[:, 1] - rest_m[:, 1]
    return float((dy[up].mean() - dy[low].mean()) * 1e3), int(up.sum()), int(low.sum())


def lip_points(sample: Sample, frame: Any, regions: TemplateRegions, count: int = LIP_SAMPLES) -> np.ndarray:
    """(N, 3) float64 area-uniform samples of a sample's surface near the template's lips, model frame.

    ``count`` samples are drawn over the whole neutral canonical mesh (seed 0) and those within
    `LIP_GATE_M` of the ``upper_lip`` or ``lower_lip`` landmark are kept, so the mouth check
    measures the lips' surface, not the few mesh vertices that happen to lie there.
    """
    from pipeline.data.occupancy import sample_surface

    if regions.upper_lip is None or regions.lower_lip is None or len(sample.faces) == 0:
        return np.zeros((0, 3))
    points, _, _ = sample_surface(
        np.asarray(sample.x_n, np.float64), np.asarray(sample.faces), count, np.random.default_rng(0)
    )
    metres = np.asarray(frame.to_metres(points))
    near = np.minimum(
        np.linalg.norm(metres - regions.upper_lip, axis=1), np.linalg.norm(metres - regions.lower_lip, axis=1)
    )
    return points[near < LIP_GATE_M]


def _mean_mm(displacement_m: np.ndarray, mask: np.ndarray) -> float:
    return float(displacement_m[mask].mean() * 1e3) if mask.any() else math.nan


def animation_checks(
    trained: TrainedModel, head: HeadModel, samples: list[Sample], settings: GenerateSettings
) -> tuple[dict[str, Any], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The mouth and expression checks of every sample, with the template's reference values.

    Returns:
        (the JSON section, per sample id its (V, 3) jaw-opened points and (V,) expression
        displacement, metres, for the pictures).
    """
    import torch

    from pipeline.model.flame import canonical_pose

    regions = template_regions(head)
    frame = trained.model.frame
    jaw_pose = canonical_pose(1, torch.float64)[0].numpy()
    jaw_pose[6] += settings.jaw_open
    psi = np.random.default_rng(settings.expression_seed).normal(0.0, settings.expression_scale, 50)
    # the template's own behaviour is the reference
    t_rest = regions.vertices
    t_jaw = _posed_template(head, np.zeros(50), jaw_pose)
    t_expr = _posed_template(head, psi, canonical_pose(1, torch.float64)[0].numpy())
    t_opening = _lip_opening_mm(t_rest, t_jaw, regions)[0]
    t_disp = np.linalg.norm(t_expr - t_rest, axis=1)
    t_face_mm, t_scalp_mm = _mean_mm(t_disp, regions.face), _mean_mm(t_disp, regions.scalp)
    rows: list[dict[str, Any]] = []
    pictures: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    template = mouth_skin(head, regions) if settings.mouth_weights == "template" else None
    for s in samples:
        rest = s.metres
        weights = skin_weights(trained, s.x_n, template)
        opened = np.asarray(frame.to_metres(deform(trained, s.x_n, None, jaw_pose, weights=weights)))
        expressed = np.asarray(frame.to_metres(deform(trained, s.x_n, psi, None, s.gate, weights)))
        lips = lip_points(s, frame, regions)
        lip_weights = skin_weights(trained, lips, template)
        lips_opened = np.asarray(frame.to_metres(deform(trained, lips, None, jaw_pose, weights=lip_weights)))
        opening, n_up, n_low = _lip_opening_mm(np.asarray(frame.to_metres(lips)), lips_opened, regions)
        disp = np.linalg.norm(expressed - rest, axis=1)
        pictures[s.id] = (opened, disp)
        face, hair = avatar_regions(rest, regions)
        face_mm, hair_mm = _mean_mm(disp, face), _mean_mm(disp, hair)
        ratio = hair_mm / face_mm if face_mm > 0 else math.nan
        mouth_ok = math.isfinite(opening) and opening >= OPENING_RATIO_MIN * t_opening
        expr_ok = (
            math.isfinite(face_mm)
            and face_mm >= FACE_RATIO_MIN * t_face_mm
            and (not hair.any() or (math.isfinite(ratio) and ratio <= HAIR_RATIO_MAX))
        )
        rows.append(
            {
                "id": s.id,
                "mouth": {
                    "opening_mm": _r(opening),
                    "upper_lip_points": n_up,
                    "lower_lip_points": n_low,
                    "passed": bool(mouth_ok),
                },
                "expression": {
                    "face_mm": _r(face_mm),
                    "hair_mm": _r(hair_mm),
                    "hair_to_face": _r(ratio),
                    "face_points": int(face.sum()),
                    "hair_points": int(hair.sum()),
                    "passed": bool(expr_ok),
                },
            }
        )
    section = {
        "jaw_open_rad": settings.jaw_open,
        "expression": {"scale": settings.expression_scale, "seed": settings.expression_seed},
        "template": {
            "opening_mm": _r(t_opening),
            "face_mm": _r(t_face_mm),
            "scalp_mm": _r(t_scalp_mm),
        },
        "criteria": {
            "mouth": f"opening_mm >= {OPENING_RATIO_MIN} x the template's",
            "expression": f"face_mm >= {FACE_RATIO_MIN} x the template's and hair_mm <= {HAIR_RATIO_MAX} x face_mm",
        },
        "samples": rows,
        "mouth_passed": sum(r["mouth"]["passed"] for r in rows),
        "expression_passed": sum(r["expression"]["passed"] for r in rows),
        "opening_mm": _stats([r["mouth"]["opening_mm"] for r in rows]),
        "face_mm": _stats([r["expression"]["face_mm"] for r in rows]),
        "hair_mm": _stats([r["expression"]["hair_mm"] for r in rows]),
    }
    return section, pictures


def mouth_skin(head: HeadModel, regions: TemplateRegions) -> TemplateSkin | None:
    """The template's mouth (`pipeline.geometry.rig.mouth_template_skin`) in the canonical pose, β = 0, metres."""
    from pipeline.geometry.rig import mouth_template_skin

    return mouth_template_skin(regions.vertices, head.faces, head.weights, head.landmarks)


def _posed_template(head: HeadModel, expression: np.ndarray, pose: np.ndarray) -> np.ndarray:
    from pipeline.eval.fit_eval import posed_head

    return posed_head(head, np.zeros(100), expression, pose)


def _r(value: float | None, digits: int = 4) -> float | None:
    return None if value is None or not math.isfinite(value) else round(float(value), digits)


def samples_sheet(
    samples: list[Sample],
    pictures: dict[str, tuple[np.ndarray, np.ndarray]],
    settings: GenerateSettings,
    vmax_m: float,
) -> np.ndarray:
    """(H, W, 3) uint8 sheet: per sample the canonical pose, the jaw opened, the expression displacement.

    Args:
        samples: the avatars.
        pictures: per sample id, (V, 3) jaw-opened points and (V,) expression displacement, metres.
        settings: tile size and jaw angle (for the labels).
        vmax_m: displacement shown as full red, metres.
    """
    from pipeline.render.camera import frame_head
    from pipeline.render.raster import render_mesh
    from pipeline.render.sheet import contact_sheet

    size = (settings.picture_size, settings.picture_size)
    tiles, labels = [], []
    for s in samples:
        camera = frame_head(s.metres, yaw_deg=25.0)
        opened, disp = pictures[s.id]
        heat = error_colors(disp, vmax=max(vmax_m, 1e-6))
        tiles += [
            render_mesh(s.metres, s.faces, vertex_colors=s.colors, camera=camera, size=size),
            render_mesh(opened, s.faces, vertex_colors=s.colors, camera=camera, size=size),
            render_mesh(s.metres, s.faces, vertex_colors=heat, camera=camera, size=size),
        ]
        labels += [s.id, f"jaw +{settings.jaw_open:g} rad", "expression displacement"]
    return contact_sheet(tiles, labels, columns=3, title="ganhead eval generate: samples")


@dataclass
class GenerateReport:
    """Result of `evaluate_generation`.

    Attributes:
        out: the report folder.
        document: the contents of ``generate.json``.
        failed: one line per sample that had no surface.
    """

    out: Path
    document: dict[str, Any]
    failed: list[str]


def evaluate_generation(
    trained: TrainedModel,
    head: HeadModel,
    out: str | Path,
    settings: GenerateSettings = GenerateSettings(),
    heldout: str | Path | None = None,
    assets: str | Path | None = None,
    dataset: str | Path | None = None,
) -> GenerateReport:
    """Sample, measure and write ``generate.json``, ``generate.md`` and ``samples.png`` under ``out``.

    Args:
        trained: the checkpoint.
        head: the head model it was trained with.
        out: report folder (created).
        settings: counts, seeds, sizes.
        heldout: a dataset folder of held-out scans for coverage, or None.
        assets: a `ganhead run` output folder whose delivered lod0 assets are rendered from the
            front into ``assets_front.png`` (`pipeline.eval.asset_renders`), or None.
        dataset: the training dataset (its ``synth.json``): hair families and skin tones of the
            samples by nearest training code (`pipeline.eval.variety`), or None.

    Raises:
        UserError: the held-out folder does not exist or its index.csv is unreadable.
    """
    from pipeline.data.scans import iter_dataset
    from pipeline.render.sheet import save_png

    out = Path(out)
    t0 = time.perf_counter()
    held = list(iter_dataset(heldout)) if heldout is not None else None
    out.mkdir(parents=True, exist_ok=True)
    samples, failed = draw_samples(trained, settings)
    meshes = [s.mesh() for s in samples]
    diversity = pairwise_diversity(meshes, settings.points)
    cover = None
    if held is not None:
        cover, gts = coverage(trained, samples, held, settings.points)
        cover["heldout"] = str(heldout)
        diversity["heldout_reference"] = pairwise_diversity(gts, settings.points)
    animation, pictures = animation_checks(trained, head, samples, settings)
    doc: dict[str, Any] = {
        "command": "ganhead eval generate",
        "checkpoint": {"path": str(trained.path), "stage": trained.stage, "step": trained.step},
        "head_model": {"source": Path(head.source.split(" ")[0]).name if head.source else "", "sha256": head.sha256},
        "settings": dataclasses.asdict(settings),
        "machine": machine_facts(),
        "samples": [{"id": s.id, "vertices": int(len(s.x_n)), "faces": int(len(s.faces))} for s in samples],
        "failed": failed,
        "diversity": diversity,
        "coverage": cover,
        "animation": animation,
    }
    if samples:
        vmax = 2.0 * (animation["template"]["face_mm"] or 1.0) * 1e-3
        save_png(out / SHEET_NAME, samples_sheet(samples, pictures, settings, vmax))
        doc["files"] = {"sheet": SHEET_NAME}
    if dataset is not None:
        from pipeline.eval.variety import training_facts, variety_report
        from pipeline.model.sampling import sample_codes

        drawn = sample_codes(
            trained.code_stats, settings.seed, settings.count, settings.truncation, sampler=settings.sampler
        )
        doc["variety"] = variety_report(trained.model, trained.scan_ids, drawn, training_facts(dataset))
    if assets is not None:
        from pipeline.eval.asset_renders import ASSET_SHEET_NAME, asset_sheet, find_assets

        paths = find_assets(assets)
        if paths:
            asset_sheet(paths, out / ASSET_SHEET_NAME)
        doc["assets"] = {"folder": str(assets), "files": [p.name for p in paths], "sheet": ASSET_SHEET_NAME}
    doc["seconds"] = round(time.perf_counter() - t0, 3)
    atomic_write_text(out / REPORT_NAME, json.dumps(doc, indent=1) + "\n")
    atomic_write_text(out / TABLE_NAME, markdown_generate(doc))
    return GenerateReport(out, doc, failed)


def _fmt(value: float | None, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _verdict(passed: bool) -> str:
    return "pass" if passed else "FAIL"


def markdown_generate(doc: dict[str, Any]) -> str:
    """``generate.md`` of a ``generate.json`` document."""
    div, cov, anim = doc["diversity"], doc["coverage"], doc["animation"]
    st = doc["settings"]
    lines = [
        f"## Generation: {len(doc['samples'])} samples (`ganhead eval generate`, seed {st['seed']}, "
        f"truncation {st['truncation']:g})",
        "",
        "| Metric | Mean | Min | Max |",
        "|---|---:|---:|---:|",
    ]
    rows = [
        ("Diversity: pair Chamfer ×10² ↑", div["chamfer_x100"], 3),
        ("Diversity: pair F@0.05", div["fscore_005"], 1),
    ]
    if "heldout_reference" in div:
        rows.append(("Held-out set's own pair Chamfer ×10² (reference)", div["heldout_reference"]["chamfer_x100"], 3))
    if cov is not None:
        rows += [
            ("Coverage: nearest-sample Chamfer ×10² ↓", cov["chamfer_x100"], 3),
            ("Coverage: nearest-sample F@0.05 ↑", cov["fscore_005"], 1),
            ("Coverage: nearest-sample colour ↓", cov["color"], 4),
        ]
    rows += [
        ("Mouth opening with the jaw, mm", anim["opening_mm"], 2),
        ("Expression: face displacement, mm", anim["face_mm"], 2),
        ("Expression: hair/scalp displacement, mm", anim["hair_mm"], 2),
    ]
    for name, s, digits in rows:
        lines.append(f"| {name} | {_fmt(s['mean'], digits)} | {_fmt(s['min'], digits)} | {_fmt(s['max'], digits)} |")
    t = anim["template"]
    n = len(anim["samples"])
    lines += [
        "",
        f"Animation checks passed: mouth {anim['mouth_passed']}/{n} ({anim['criteria']['mouth']}), "
        f"expression {anim['expression_passed']}/{n} ({anim['criteria']['expression']}). Template reference "
        f"(β = 0): opening {_fmt(t['opening_mm'], 2)} mm for jaw +{anim['jaw_open_rad']:g} rad, face "
        f"{_fmt(t['face_mm'], 2)} mm and scalp {_fmt(t['scalp_mm'], 3)} mm for "
        f"ψ ~ N(0, {anim['expression']['scale']:g}²).",
        "",
        "| Sample | Opening mm | Face mm | Hair mm | Hair/face | Mouth | Expression |",
        "|---|---:|---:|---:|---:|---|---|",
    ]
    for r in anim["samples"]:
        m, e = r["mouth"], r["expression"]
        lines.append(
            f"| {r['id']} | {_fmt(m['opening_mm'], 2)} | {_fmt(e['face_mm'], 2)} | {_fmt(e['hair_mm'], 2)} | "
            f"{_fmt(e['hair_to_face'], 3)} | {_verdict(m['passed'])} | {_verdict(e['passed'])} |"
        )
    if cov is not None:
        lines += ["", "| Held-out scan | Nearest sample | Chamfer ×10² | F@0.05 | Colour |", "|---|---|---:|---:|---:|"]
        for r in cov["scans"]:
            lines.append(
                f"| {r['id']} | {r['nearest_sample']} | {_fmt(r['chamfer_x100'], 3)} | {_fmt(r['fscore_005'], 1)} | "
                f"{_fmt(r['color'], 4)} |"
            )
    machine = doc["machine"]
    lines += [
        "",
        f"Checkpoint `{doc['checkpoint']['path']}` (stage {doc['checkpoint']['stage']}, step "
        f"{doc['checkpoint']['step']}); {st['points']} samples per surface; mesh grid {st['resolution']}³. "
        f"Machine: {machine['platform']}, {machine['cpu_count']} CPUs, torch {machine['torch']}; "
        f"{doc['seconds']:.0f} s in all.",
        "Distances as in `ganhead eval fit` (normalised by the GT's bbox, cropped above its bust cut); a "
        "diversity pair averages both directions. Coverage poses every sample into each held-out scan's pose "
        "and expression before comparing.",
    ]
    if doc["failed"]:
        lines += ["", "Failed: " + "; ".join(doc["failed"])]
    return "\n".join(lines) + "\n"
