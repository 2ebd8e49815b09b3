"""FLAME-layout fitting of scans without parameters (``ganhead data fit-flame``).

Per scan, estimate identity β (100), expression ψ (50), pose θ (15: root, neck, jaw, eyes),
scale and translation such that the scan's points satisfy ``p_scan ≈ scale · v(β, ψ, θ) + transl``
(the dataset contract of `pipeline.data`), with ``v`` the posed vertices of
`pipeline.model.flame.FlameLayer`.

1. **Rigid initialisation.** With landmarks (``DIR/<id>/<id>_landmarks.json``: ``{name: [x, y, z]}``
   in the scan file's frame, names as in the head model's ``landmarks``, at least 4): a similarity
   transform by Umeyama. Otherwise the scan is taken as Y up, face +Z, in metres (what
   `pipeline.data.scans` normalises to), and rigid trimmed ICP of the model's face region
   (template → nearest scan samples, the closest 70 % of pairs) runs from 15 starts: the nose put
   on the frontmost midline point 12, 15, … 24 cm below the top of the scan, each at yaw −20°, 0°,
   20°. The start with the lowest trimmed face error wins; the frontmost point alone is not used
   because bangs or voluminous hair are often in front of the nose.
2. **Optimisation** (Adam, torch, ``--iterations`` steps, default 400): point-to-plane distances
   both ways, model skin → nearest scan sample and scan samples → nearest model vertex, each robust
   so the hair and shoulders the head model lacks do not pull it: Geman–McClure with a scale
   shrinking from 10 to 3 mm; pairs farther apart than a gate shrinking from 3 to 1 cm, or whose
   normals differ by more than 60° (the inside of a hair sheet faces the head), are ignored; where
   hair may lie (the forehead above the brows, for bangs, the temples and the cranium) only pairs
   closer than 6 mm count. The face below the brows weighs 4×, the hair-prone skin 0.5×. Priors:
   ‖β‖², ‖ψ‖², (log scale)² (the model is metric, β carries head size), small neck and jaw
   rotations; the eyes are held near zero (their rotation is invisible in geometry). The first
   30 % of the steps move only scale, translation and the root rotation.

Measured on synthetic scans whose parameters are known (`pipeline.benchmarks.fit_flame`, 128³ scans with hair,
400 steps): mean face-region vertex error 1.2-1.8 mm, mean face-surface distance 0.3-0.7 mm,
6-15 s per scan on one core of the 2-core VM.

The result is written as the contract's ``<id>_flame.npz`` (``DIR/flame_params/`` for the
FaceVerse layout, whose parameters refer to GANHead's flipped frame) and summarised in
``DIR/fit_report.json`` (per scan: ``face_mm``, the mean distance of the scan's face samples to
the fitted model surface; ``scan_mm``, the same over every scan sample within 1 cm of the model's
skin; iterations; seconds).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.atomic import atomic_write_text
from pipeline.model.head_model import HeadModel

REPORT_NAME = "fit_report.json"
DEFAULT_ITERATIONS = 400
N_SAMPLES = 20_000
SAMPLE_SEED = 0
FACE_WEIGHT, CRANIUM_WEIGHT = 4.0, 0.5
NORMAL_AGREEMENT = 0.5  # cos 60°: pairs whose normals differ more are not the same surface
CRANIUM_GATE = 0.006  # metres: the cranium is usually under hair, so only very close pairs count there
PRIOR_BETA, PRIOR_PSI, PRIOR_SCALE = 1e-3, 5e-4, 20.0
PRIOR_NECK, PRIOR_JAW, PRIOR_EYES = 1e-3, 1e-3, 1.0
GATE_START, GATE_END = 0.03, 0.01  # metres: pairs farther apart are ignored
ROBUST_START, ROBUST_END = 0.01, 0.003  # Geman-McClure scale, metres
RIGID_FRACTION = 0.3


@dataclass
class FitResult:
    """The fitted parameters of one scan (in the frame of the points given to `fit_points`).

    Attributes:
        betas: (100,) float32.
        expression: (50,) float32.
        pose: (15,) float32 axis-angle radians.
        scale: points per model metre.
        transl: (3,) float32, metres of that frame.
        face_mm: mean distance of the scan samples whose closest model point is on the face region
            (within 1 cm) to the fitted model surface, mm.
        scan_mm: the same over all scan samples within 1 cm of the model's skin, mm.
        iterations: optimisation steps run.
        seconds: wall time of the fit.
        init: how the rigid start was found.
    """

    betas: np.ndarray
    expression: np.ndarray
    pose: np.ndarray
    scale: float
    transl: np.ndarray
    face_mm: float
    scan_mm: float
    iterations: int
    seconds: float
    init: str


def _skin_mask(model: HeadModel) -> np.ndarray:
    skin = np.ones(model.n_vertices, bool) if model.part_ids is None else model.part_ids == 0
    f = model.faces
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    ring = np.unique(uniq[counts == 1])
    if len(ring):  # the open neck and a band above it: a scan continues there, the model stops
        band = model.v_template[:, 1] < model.v_template[ring, 1].max() + 0.01
        skin &= ~band
    return skin


def _brow_height(model: HeadModel) -> float:
    """Height (template, metres) above which hair may cover the skin: 2 cm above the eyeball centres."""
    v = model.v_template.astype(np.float64)
    eyes = (model.j_regressor.astype(np.float64) @ v)[3:5]
    return float(eyes[:, 1].mean()) + 0.02


def _cranium_mask(model: HeadModel, skin: np.ndarray) -> np.ndarray:
    """Skin that hair may cover: the forehead above the brows (bangs), the temples and the cranium."""
    if model.face_mask is None:
        return np.zeros(model.n_vertices, bool)
    v = model.v_template
    face_top = v[model.face_mask, 1].max()
    cranium = skin & ~model.face_mask & (v[:, 1] > face_top - 0.03)
    forehead = skin & model.face_mask & (v[:, 1] > _brow_height(model))
    return cranium | forehead


def _vertex_weights(model: HeadModel, skin: np.ndarray) -> np.ndarray:
    w = np.where(skin, 1.0, 0.0)
    if model.face_mask is not None:
        w = np.where(model.face_mask & skin, FACE_WEIGHT, w)
        w = np.where(_cranium_mask(model, skin), CRANIUM_WEIGHT, w)
    return w.astype(np.float32)


def umeyama(
    src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None, with_scale: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising Σ w ‖s R src + t − dst‖² (Umeyama 1991).

    Args:
        src: (N, 3) float points; dst: (N, 3) float points; weights: (N,) float or None.
        with_scale: estimate s; otherwise s = 1 (a rigid transform).

    Returns:
        (scale, rotation (3, 3), translation (3,)).
    """
    w = np.ones(len(src)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    xs, xd = src - mu_s, dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    u, sig, vt = np.linalg.svd(cov)
    d = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2, 2] = -1.0
    rot = u @ d @ vt
    var = float(w @ np.sum(xs**2, axis=1))
    scale = float(np.trace(np.diag(sig) @ d) / max(var, 1e-12)) if with_scale else 1.0
    return scale, rot, mu_d - scale * rot @ mu_s


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def _axis_angle(rot: np.ndarray) -> np.ndarray:
    cos = np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    if angle < 1e-8:
        return np.zeros(3)
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    return axis / (2.0 * np.sin(angle)) * angle


def rigid_init(
    model: HeadModel,
    points: np.ndarray,
    tree: Any,
    landmarks: dict[str, np.ndarray] | None = None,
) -> tuple[float, np.ndarray, np.ndarray, str]:
    """A similarity (s, R, t) with ``points ≈ s R v_template + t``.

    Args:
        model: the head model.
        points: (N, 3) float64 scan samples (Y up, face +Z, metres, any origin).
        tree: a `scipy.spatial.cKDTree` of ``points``.
        landmarks: scan-frame landmark positions by model landmark name, or None.

    Returns:
        (scale, rotation, translation, a note on how it was found).
    """
    v = model.v_template.astype(np.float64)
    skin = _skin_mask(model)
    if landmarks:
        names = [n for n in landmarks if n in model.landmarks]
        if len(names) >= 4:
            src = v[[model.landmarks[n] for n in names]]
            dst = np.array([landmarks[n] for n in names], np.float64)
            s, rot, t = umeyama(src, dst)
            return s, rot, t, f"landmarks ({len(names)})"
    top = points[:, 1].max()
    head = points[points[:, 1] > top - 0.3]
    centre_x = float(np.median(head[:, 0]))
    midline = head[np.abs(head[:, 0] - centre_x) < 0.03]
    nose_model = v[model.landmarks["nose_tip"]] if "nose_tip" in model.landmarks else v[np.argmax(v[:, 2])]
    use = (model.face_mask & skin) if model.face_mask is not None else skin
    src = v[use]
    weights = _vertex_weights(model, skin)[use].astype(np.float64)
    best: tuple[float, float, np.ndarray, np.ndarray, str] | None = None
    # the nose is 12-24 cm below the top of the bust (more with big hair); the frontmost point
    # at that height is where it starts; the face-only trimmed error picks the right start
    for drop in (0.12, 0.15, 0.18, 0.21, 0.24):
        row = midline[np.abs(midline[:, 1] - (top - drop)) < 0.01]
        if len(row) == 0:
            continue
        front = row[np.argmax(row[:, 2])]
        for yaw in (-20.0, 0.0, 20.0):
            rot = _rot_y(yaw)
            s = 1.0
            t = front - rot @ nose_model
            err = np.inf
            for _ in range(20):
                dist, idx = tree.query(s * src @ rot.T + t)
                keep = dist <= np.quantile(dist, 0.7)
                err = float(np.average(dist[keep], weights=weights[keep]))
                _, rot, t = umeyama(src[keep], points[idx[keep]], weights[keep], with_scale=False)
            if best is None or err < best[0]:
                best = (err, s, rot, t, f"drop {drop * 100:.0f} cm, yaw {yaw:+.0f}°")
    if best is None:
        return 1.0, np.eye(3), points.mean(axis=0) - v.mean(axis=0), "centroid"
    err, s, rot, t, start = best
    return s, rot, t, f"face ICP from {start} ({err * 1e3:.1f} mm)"


def _vertex_normals_torch(verts: Any, faces: Any) -> Any:
    import torch

    tri = verts[faces]
    fn = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)
    normals = torch.zeros_like(verts)
    for k in range(3):
        normals.index_add_(0, faces[:, k], fn)
    return normals / normals.norm(dim=1, keepdim=True).clamp_min(1e-12)


def fit_points(
    model: HeadModel,
    points: np.ndarray,
    normals: np.ndarray,
    iterations: int = DEFAULT_ITERATIONS,
    landmarks: dict[str, np.ndarray] | None = None,
) -> FitResult:
    """Fit the head model to oriented scan samples.

    Args:
        model: the head model.
        points: (N, 3) float scan surface samples, Y up, face +Z, metres (any origin).
        normals: (N, 3) float outward unit normals at the samples.
        iterations: Adam steps (>= 10).
        landmarks: scan-frame landmarks by model landmark name, or None.

    Returns:
        The fit, in the frame of ``points``.
    """
    import torch

    if iterations < 10:
        raise ValueError(f"iterations: expected >= 10, got {iterations}")
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # bit-identical whatever the process's thread count, and faster for V ≈ 5k
    try:
        return _fit(model, points, normals, iterations, landmarks)
    finally:
        torch.set_num_threads(before)


def _fit(
    model: HeadModel,
    points: np.ndarray,
    normals: np.ndarray,
    iterations: int,
    landmarks: dict[str, np.ndarray] | None,
) -> FitResult:
    import torch
    from scipy.spatial import cKDTree

    from pipeline.model.flame import FlameLayer

    t_start = time.perf_counter()
    pts = np.asarray(points, np.float64)
    nrm = np.asarray(normals, np.float64)
    tree = cKDTree(pts)
    s0, rot0, t0, how = rigid_init(model, pts, tree, landmarks)
    layer = FlameLayer(model)
    skin = _skin_mask(model)
    skin_np = np.nonzero(skin)[0]
    skin_idx = torch.from_numpy(skin_np)
    weights = torch.from_numpy(_vertex_weights(model, skin)[skin])
    cranium = _cranium_mask(model, skin)[skin]
    faces_t = layer.faces
    j0 = model.j_regressor.astype(np.float64)[0] @ model.v_template.astype(np.float64)
    # p = s (R x + (I - R) J0) + transl  ⇔  the ICP similarity s R x + t
    transl0 = t0 - s0 * (np.eye(3) - rot0) @ j0
    dtype = torch.float32
    betas = torch.zeros(1, 100, dtype=dtype, requires_grad=True)
    psi = torch.zeros(1, 50, dtype=dtype, requires_grad=True)
    pose = torch.zeros(1, 15, dtype=dtype)
    pose[0, :3] = torch.from_numpy(_axis_angle(rot0)).to(dtype)
    pose.requires_grad_(True)
    log_s = torch.tensor([np.log(s0)], dtype=dtype, requires_grad=True)
    transl = torch.from_numpy(transl0[None]).to(dtype).requires_grad_(True)
    pts_t = torch.from_numpy(pts).to(dtype)
    nrm_t = torch.from_numpy(nrm).to(dtype)
    opt = torch.optim.Adam(
        [{"params": [betas, psi], "lr": 0.02}, {"params": [pose], "lr": 0.004}, {"params": [log_s, transl], "lr": 1e-3}]
    )
    base_lr = [g["lr"] for g in opt.param_groups]
    n_rigid = max(1, int(RIGID_FRACTION * iterations))
    eye_mask = torch.zeros(15, dtype=dtype)
    eye_mask[9:] = 1.0
    for it in range(iterations):
        frac = it / max(iterations - 1, 1)
        gate = GATE_START + (GATE_END - GATE_START) * frac
        sigma = ROBUST_START + (ROBUST_END - ROBUST_START) * frac
        for g, lr in zip(opt.param_groups, base_lr, strict=True):
            g["lr"] = lr * (0.55 + 0.45 * np.cos(np.pi * frac))
        opt.zero_grad()
        out = layer(betas, psi, pose)
        verts = torch.exp(log_s) * out.vertices[0] + transl[0]
        vn = _vertex_normals_torch(verts, faces_t)[skin_idx]
        model_pts = verts[skin_idx]
        mp = model_pts.detach().numpy().astype(np.float64)
        # model skin → nearest scan sample (point-to-plane on the scan's normal)
        vn_np = vn.detach().numpy()
        dist, idx = tree.query(mp, distance_upper_bound=gate)
        ok = np.isfinite(dist) & (~cranium | (dist < CRANIUM_GATE))
        # compatible normals only: the inside of a hair sheet faces the head, the model faces out
        ok[ok] &= np.einsum("ij,ij->i", vn_np[ok], nrm[idx[ok]]) > NORMAL_AGREEMENT
        sel1 = torch.from_numpy(np.nonzero(ok)[0])
        idx_t = torch.from_numpy(idx[ok])
        r1 = ((model_pts[sel1] - pts_t[idx_t]) * nrm_t[idx_t]).sum(dim=1)
        w1 = weights[sel1]
        loss1 = (w1 * (r1**2 / (r1**2 + sigma**2))).sum() / weights.sum()
        # scan samples → nearest model skin vertex (point-to-plane on the model's normal)
        d2, j2 = cKDTree(mp).query(pts, distance_upper_bound=gate)
        ok2 = np.isfinite(d2)
        ok2[ok2] &= ~cranium[j2[ok2]] | (d2[ok2] < CRANIUM_GATE)
        ok2[ok2] &= np.einsum("ij,ij->i", vn_np[j2[ok2]], nrm[ok2]) > NORMAL_AGREEMENT
        sel2 = np.nonzero(ok2)[0]
        if len(sel2):
            sel_t, j2_t = torch.from_numpy(sel2), torch.from_numpy(j2[sel2])
            r2 = ((pts_t[sel_t] - model_pts[j2_t]) * vn[j2_t]).sum(dim=1)
            w2 = weights[j2_t]
            loss2 = (w2 * (r2**2 / (r2**2 + sigma**2))).sum() / max(float(w2.sum()), 1.0)
        else:
            loss2 = torch.zeros((), dtype=dtype)
        prior = PRIOR_BETA * (betas**2).sum() + PRIOR_PSI * (psi**2).sum() + PRIOR_SCALE * (log_s**2).sum()
        prior = prior + PRIOR_NECK * (pose[0, 3:6] ** 2).sum() + PRIOR_JAW * (pose[0, 6:9] ** 2).sum()
        prior = prior + PRIOR_EYES * ((pose[0] * eye_mask) ** 2).sum()
        loss = loss1 + loss2 + prior
        loss.backward()
        if it < n_rigid:  # first only the similarity (scale, translation, root rotation)
            betas.grad = None
            psi.grad = None
            pose.grad[0, 3:] = 0.0
        opt.step()
    with torch.no_grad():
        out = layer(betas, psi, pose)
        verts = (torch.exp(log_s) * out.vertices[0] + transl[0]).numpy().astype(np.float64)
    # report: scan samples near the model's face → model surface, and near the whole skin
    from pipeline.data.synth.sdf import MeshSDF

    skin_faces = model.faces[skin[model.faces].all(axis=1)]
    d_scan, face_of, _ = MeshSDF(verts, skin_faces).closest(pts)
    face = model.face_mask if model.face_mask is not None else skin
    on_face = face[skin_faces[face_of]].all(axis=1) & (d_scan < GATE_END)
    near = d_scan < GATE_END
    return FitResult(
        betas=betas.detach().numpy()[0].astype(np.float32),
        expression=psi.detach().numpy()[0].astype(np.float32),
        pose=pose.detach().numpy()[0].astype(np.float32),
        scale=float(torch.exp(log_s).item()),
        transl=transl.detach().numpy()[0].astype(np.float32),
        face_mm=float(d_scan[on_face].mean() * 1e3) if on_face.any() else float("nan"),
        scan_mm=float(d_scan[near].mean() * 1e3) if near.any() else float("nan"),
        iterations=iterations,
        seconds=time.perf_counter() - t_start,
        init=how,
    )


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, count: int = N_SAMPLES, seed: int = SAMPLE_SEED
) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform surface samples and their face normals (deterministic for a seed).

    Returns:
        (points (count, 3) float64, unit normals (count, 3) float64).
    """
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(faces)]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(len(tri), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    pts = np.einsum("nk,nkc->nc", bary, tri[face])
    nrm = cross[face] / np.maximum(area[face, None], 1e-20)
    return pts, nrm


# ------------------------------------------------------------------------------------------ datasets


@dataclass
class FitRecord:
    """One scan's line in ``fit_report.json``.

    Attributes:
        id: scan id.
        status: ``fitted``, ``kept`` (already had parameters) or ``skipped`` (unreadable).
        reason: why it was kept or skipped, else "".
        face_mm: mean distance of the scan's face samples to the fitted model, mm (fitted only).
        scan_mm: the same over every scan sample within 1 cm of the model's skin, mm (fitted only).
        iterations: optimisation steps.
        seconds: time for this scan.
        scale: fitted scale (scan units per model metre).
        init: how the rigid start was found.
        params_file: the written parameter file.
    """

    id: str
    status: str
    reason: str = ""
    face_mm: float | None = None
    scan_mm: float | None = None
    iterations: int = 0
    seconds: float = 0.0
    scale: float | None = None
    init: str = ""
    params_file: str = ""


@dataclass
class FitReport:
    """Result of `fit_dataset`."""

    root: Path
    records: list[FitRecord] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def skipped(self) -> list[FitRecord]:
        return [r for r in self.records if r.status == "skipped"]

    @property
    def fitted(self) -> list[FitRecord]:
        return [r for r in self.records if r.status == "fitted"]


def _read_landmarks(path: Path, to_model: Callable[[np.ndarray], np.ndarray]) -> dict[str, np.ndarray] | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        out = {str(k): np.asarray(v, np.float64).reshape(3) for k, v in data.items()}
    except (ValueError, TypeError, AttributeError) as err:
        raise ValueError(f"{path}: expected {{name: [x, y, z]}} ({err})") from err
    if not all(np.isfinite(p).all() for p in out.values()):
        raise ValueError(f"{path}: landmarks contain NaN or Inf")
    names = list(out)
    moved = to_model(np.stack([out[n] for n in names])) if names else np.zeros((0, 3))
    return dict(zip(names, moved, strict=True))


_WORKER_MODEL: HeadModel | None = None


def _init_worker(model: HeadModel) -> None:
    global _WORKER_MODEL
    _WORKER_MODEL = model
    import torch

    torch.set_num_threads(1)


def fit_entry(entry: Any, iterations: int, model: HeadModel | None = None) -> FitRecord:
    """Load one `pipeline.data.scans.ScanEntry`, fit it and write its ``<id>_flame.npz``.

    The scan is read *without* its parameters (so a refit starts from scratch), fitted in the
    ingest's normalised model frame, and the result is mapped back to the frame the contract's
    parameters refer to (the file's frame; GANHead's flipped frame for the FaceVerse layout).
    """
    import torch

    from pipeline.data.scans import FlameParams, ScanError, load_scan, save_flame_params

    model = model if model is not None else _WORKER_MODEL
    assert model is not None, "fit_entry: no head model (worker not initialised)"
    t0 = time.perf_counter()
    try:
        scan = load_scan(entry.mesh_path, None, scan_id=entry.id, layout=entry.layout, root=entry.root)
        lm_path = entry.mesh_path.parent / f"{entry.id}_landmarks.json"
        landmarks = _read_landmarks(lm_path, scan.normalization.to_model)
    except (ScanError, ValueError) as err:
        return FitRecord(entry.id, "skipped", reason=str(err), seconds=time.perf_counter() - t0)
    pts, nrm = sample_surface(scan.vertices, scan.faces)
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # bit-identical fits whatever the worker count
    try:
        res = fit_points(model, pts, nrm, iterations, landmarks)
    finally:
        torch.set_num_threads(before)
    norm = scan.normalization
    # model frame v_n = S·R·p + T; the parameters' frame p' = R·p + pre (pre: FaceVerse's z centring)
    pre = np.zeros(3)
    if entry.layout == "faceverse":
        flipped = norm.to_scan(scan.vertices) @ norm.rotation.T
        pre[2] = -(flipped[:, 2].max() + flipped[:, 2].min()) / 2
    scale = res.scale / norm.scale
    transl = (res.transl.astype(np.float64) - norm.translation) / norm.scale + pre
    params = FlameParams(res.betas, res.expression, res.pose, scale, transl.astype(np.float32))
    if entry.layout == "faceverse":
        out = entry.root / "flame_params" / f"{entry.id}_flame.npz"
        out.parent.mkdir(parents=True, exist_ok=True)
    else:
        out = entry.mesh_path.parent / f"{entry.id}_flame.npz"
    save_flame_params(out, params)
    return FitRecord(
        entry.id,
        "fitted",
        face_mm=round(res.face_mm, 4),
        scan_mm=round(res.scan_mm, 4),
        iterations=res.iterations,
        seconds=round(time.perf_counter() - t0, 3),
        scale=round(scale, 6),
        init=res.init,
        params_file=str(out.relative_to(entry.root)),
    )


def fit_dataset(
    root: str | Path,
    model: HeadModel,
    iterations: int = DEFAULT_ITERATIONS,
    workers: int = 1,
    refit: bool = False,
    progress: bool = False,
    on_record: Callable[[FitRecord], None] | None = None,
) -> FitReport:
    """Fit every scan of a dataset that has no FLAME parameters (all of them with ``refit``).

    Writes each ``<id>_flame.npz`` and ``root/fit_report.json``.

    Args:
        root: dataset folder (ours or the FaceVerse layout, see `pipeline.data.scans`).
        model: the head model.
        iterations: Adam steps per scan.
        workers: processes; 1 runs here. Results do not depend on it.
        refit: also fit scans that already have parameters (overwriting an npz of ours).
        progress: show a rich progress bar.
        on_record: called with each finished record.

    Raises:
        UserError: the folder does not exist or its index.csv is unreadable.
    """
    from pipeline.data.scans import list_dataset

    root = Path(root)
    listing = list_dataset(root)
    t0 = time.perf_counter()
    records = [FitRecord(s.id, "skipped", reason=s.line) for s in listing.skipped]
    todo = []
    for entry in listing.entries:
        if entry.params_path is not None and not refit:
            records.append(FitRecord(entry.id, "kept", reason=f"has parameters {entry.params_path.name} (use --refit)"))
        else:
            todo.append(entry)
    bar = None
    if progress and todo:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        from pipeline.console import console

        bar = Progress(
            TextColumn("fit-flame"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=console
        )
        bar.start()
        job = bar.add_task("fit", total=len(todo))
    order = {e.id: e.index for e in listing.entries}

    def done(rec: FitRecord) -> None:
        records.append(rec)
        if on_record is not None:
            on_record(rec)
        if bar is not None:
            bar.advance(job)

    try:
        if workers <= 1 or len(todo) <= 1:
            for entry in todo:
                done(fit_entry(entry, iterations, model))
        else:
            with ProcessPoolExecutor(
                max_workers=min(workers, len(todo)), initializer=_init_worker, initargs=(model,)
            ) as pool:
                futures = [pool.submit(fit_entry, entry, iterations) for entry in todo]
                for fut in as_completed(futures):
                    done(fut.result())
    finally:
        if bar is not None:
            bar.stop()
    records.sort(key=lambda r: (order.get(r.id, -1), r.id))
    report = FitReport(root=root, records=records, seconds=time.perf_counter() - t0)
    doc = {
        "command": "ganhead data fit-flame",
        "iterations": iterations,
        "head_model": {"source": Path(model.source.split(" ")[0]).name, "sha256": model.sha256},
        "meaning": "p_scan ≈ scale · v(β, ψ, θ) + transl; face_mm: mean distance (mm) of the scan's face samples "
        "to the fitted model surface; scan_mm: the same over every scan sample within 1 cm of the model's skin",
        "scans": [{k: v for k, v in asdict(r).items() if v not in (None, "")} for r in records],
    }
    atomic_write_text(root / REPORT_NAME, json.dumps(doc, indent=1) + "\n")
    return report


def face_vertex_error_mm(model: HeadModel, truth: dict[str, np.ndarray], fit: dict[str, np.ndarray]) -> float:
    """Mean distance (mm) between the face-region vertices of two parameter sets, each mapped by its scale/transl.

    Args:
        model: the head model.
        truth, fit: dicts with ``betas``, ``expression``, ``pose``, ``scale``, ``transl`` (the contract's npz).
    """
    import torch

    from pipeline.model.flame import FlameLayer

    layer = FlameLayer(model)

    def posed(p: dict[str, np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            out = layer(
                torch.from_numpy(np.asarray(p["betas"], np.float32)[None]),
                torch.from_numpy(np.asarray(p["expression"], np.float32)[None]),
                torch.from_numpy(np.asarray(p["pose"], np.float32)[None]),
            )
        return float(p["scale"]) * out.vertices[0].numpy().astype(np.float64) + np.asarray(p["transl"], np.float64)

    face = model.face_mask if model.face_mask is not None else np.ones(model.n_vertices, bool)
    if model.part_ids is not None:
        face = face & (model.part_ids == 0)
    return float(np.linalg.norm(posed(truth)[face] - posed(fit)[face], axis=1).mean() * 1e3)
