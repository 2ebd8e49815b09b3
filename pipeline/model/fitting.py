"""Raw-scan fitting (paper eq. 16): auto-decoder inversion of a trained GANHead.

The upstream repository releases no fitting code (docs/model.md §5.6); this
follows the paper's description: the networks stay frozen, new codes z_shape, z_detail, z_color
are optimised against the scan's prepared samples, and the FLAME-layout parameters β, θ, ψ start
from the scan's fit (``<id>_flame.npz``) and are refined with them.

Two phases, each with Adam:

1. **geometry** (``steps_geometry``): z_shape and (with ``optimize_flame``) β, θ, ψ, on the stage-1
   occupancy objective: BCE of the max-over-roots logit of deformed samples (2000 near-surface +
   250 uniform per step, implicit-differentiation gradients through the roots, which also reach
   β, θ, ψ), plus the stage-1 code regularisation and a quadratic prior keeping β, θ, ψ near
   their initial fit.
2. **appearance** (``steps_appearance``): z_detail and z_color with the geometry fixed, on the
   stage-2 3D objective (normal 1 − cos, colour squared error, code regularisation). Because the
   geometry no longer changes, the canonical correspondences of a pool of surface samples are
   found once and reused every step.

Losses are evaluated before and after on fixed subsets of the samples (`FitResult.before`,
`FitResult.after`), so a fit reports what it gained. Points are in the model frame; colours in
T's [−1, 1].
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from pipeline.errors import UserError
from pipeline.model.deformer import VAL_PAD, ModelFrame, Subject
from pipeline.model.ganhead import GANHead, LatentCodes


@dataclass
class FitTarget:
    """The prepared samples of one scan (model frame).

    Attributes:
        occ_points: (2N, 3) float32 occupancy points, first N near-surface, then N uniform.
        occ_labels: (2N,) float32, 1 inside.
        surface_points: (M, 3) float32 surface samples.
        surface_normals: (M, 3) float32 unit outward normals.
        surface_colors: (M, 3) float32 RGB in [−1, 1].
        betas: (100,) float32 initial β.
        expression: (50,) float32 initial ψ.
        pose: (15,) float32 initial θ (axis-angle radians).
    """

    occ_points: torch.Tensor
    occ_labels: torch.Tensor
    surface_points: torch.Tensor
    surface_normals: torch.Tensor
    surface_colors: torch.Tensor
    betas: torch.Tensor
    expression: torch.Tensor
    pose: torch.Tensor

    @property
    def n_near(self) -> int:
        return int(self.occ_points.shape[0]) // 2


@dataclass(frozen=True)
class FitConfig:
    """Fitting settings.

    Attributes:
        steps_geometry: Adam steps of the geometry phase.
        steps_appearance: Adam steps of the appearance phase.
        lr_codes: learning rate of the codes.
        lr_flame: learning rate of β, θ, ψ.
        optimize_flame: refine β, θ, ψ (else they stay at the initial fit).
        near: near-surface occupancy points per step.
        uniform: uniform occupancy points per step.
        surface: surface samples per step.
        surface_pool: surface samples whose correspondences are found once for the appearance phase.
        eval_points: occupancy / surface samples of the before/after evaluation.
        reg: λ of the code regularisation (1e-3, as in training; z_shape's counts twice).
        flame_prior: λ of mean((β − β₀)²) + mean((ψ − ψ₀)²) + mean((θ − θ₀)²).
        broyden_steps: Broyden steps of the geometry phase (None = the preset's stage-1 value).
        warm_roots: in the geometry phase an occupancy sample drawn again starts Broyden from its
            root of the previous draw, with that root's exact J⁻¹, as one candidate; only samples
            seen for the first time, and those whose warm root does not converge, get the full
            search from every bone-wise guess.
        warm_steps: Broyden steps from a warm root.
        seed: seed of every sample draw.
    """

    steps_geometry: int = 150
    steps_appearance: int = 150
    lr_codes: float = 5e-3
    lr_flame: float = 1e-3
    optimize_flame: bool = True
    near: int = 1000
    uniform: int = 125
    surface: int = 1000
    surface_pool: int = 4000
    eval_points: int = 2000
    reg: float = 1e-3
    flame_prior: float = 0.1
    broyden_steps: int | None = None
    warm_roots: bool = True
    warm_steps: int = 10
    seed: int = 0


@dataclass
class FitResult:
    """A fitted avatar.

    Attributes:
        codes: (1, n) fitted codes.
        betas: (1, 100) fitted β.
        expression: (1, 50) fitted ψ.
        pose: (1, 15) fitted θ.
        before: evaluation losses at the initial codes (occupancy, occ_accuracy, normal, color).
        after: the same after fitting.
        history: one row per step: ``phase`` (1 geometry, 2 appearance), ``step`` and the losses.
    """

    codes: LatentCodes
    betas: torch.Tensor
    expression: torch.Tensor
    pose: torch.Tensor
    before: dict[str, float]
    after: dict[str, float]
    history: list[dict[str, float]] = field(default_factory=list)


ProgressFn = Callable[[int, int, dict[str, float]], None]


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    n = mask.sum()
    if int(n) == 0:
        return (values * 0.0).sum()
    return torch.where(mask, values, torch.zeros_like(values)).sum() / n


@dataclass
class _Surface:
    """Correspondences of surface samples, found once with the geometry fixed."""

    x_n: torch.Tensor
    feature: torch.Tensor
    weights: torch.Tensor
    valid: torch.Tensor
    normals: torch.Tensor
    colors: torch.Tensor


class _RootCache:
    """Each occupancy sample's last root x_c (canonical-with-β, model frame) and J⁻¹ there."""

    def __init__(self, n: int, device: torch.device) -> None:
        self.x_c = torch.zeros(n, 3, device=device)
        self.jac_inv = torch.zeros(n, 3, 3, device=device)
        self.known = torch.zeros(n, dtype=torch.bool, device=device)


class _Fitter:
    def __init__(self, model: GANHead, target: FitTarget, config: FitConfig) -> None:
        self.model = model
        self.config = config
        self.device = next(model.parameters()).device
        dev = self.device
        self.t = FitTarget(**{k: v.to(dev) for k, v in target.__dict__.items()})
        self.rng = np.random.default_rng(config.seed)
        n_occ = self.t.occ_points.shape[0]
        self.eval_occ = torch.from_numpy(self.rng.integers(0, n_occ, size=config.eval_points)).to(dev)
        n_surf = self.t.surface_points.shape[0]
        self.eval_surf = torch.from_numpy(self.rng.integers(0, n_surf, size=config.eval_points)).to(dev)
        self.pool = torch.from_numpy(self.rng.integers(0, n_surf, size=config.surface_pool)).to(dev)
        self.roots = _RootCache(n_occ, dev)

    # ------------------------------------------------------------------------------ pieces
    def subject(self, betas: torch.Tensor, expression: torch.Tensor, pose: torch.Tensor) -> Subject:
        return self.model.subject(betas, expression, pose)

    def occupancy_loss(
        self, idx: torch.Tensor, z_shape: torch.Tensor, subject: Subject, grad: bool
    ) -> tuple[torch.Tensor, float]:
        volume = self.model.feature_volume(z_shape)
        out = self.model.deformed_occupancy(
            self.t.occ_points[idx][None],
            subject,
            volume,
            max_steps=self.config.broyden_steps,
            exact_init_jacobian=grad,
            implicit_grad=grad,
        )
        labels = self.t.occ_labels[idx][None]
        bce = F.binary_cross_entropy_with_logits(out.logit, labels, reduction="none")
        with torch.no_grad():
            correct = ((out.logit > 0).float() == labels) & out.valid
            accuracy = float(correct.sum() / out.valid.sum().clamp_min(1))
        return _masked_mean(bce, out.valid), accuracy

    def occupancy_loss_warm(
        self, idx: torch.Tensor, z_shape: torch.Tensor, subject: Subject
    ) -> tuple[torch.Tensor, float]:
        """`occupancy_loss` with gradients, roots warm-started from each sample's previous draw."""
        model, deformer, cache = self.model, self.model.deformer, self.roots
        volume = model.feature_volume(z_shape)
        x_d = self.t.occ_points[idx][None]
        n = len(idx)
        x_c = torch.zeros(1, n, 3, device=self.device)
        valid = torch.zeros(1, n, dtype=torch.bool, device=self.device)
        known = cache.known[idx]
        if bool(known.any()):
            hit = known.nonzero().squeeze(1)
            roots, ok = deformer.refine_roots(
                x_d[:, hit], subject, cache.x_c[idx[hit]], cache.jac_inv[idx[hit]], self.config.warm_steps
            )
            x_c[:, hit], valid[:, hit] = roots, ok
        search = (~valid[0]).nonzero().squeeze(1)
        if search.numel():

            def logits(x_n: torch.Tensor) -> torch.Tensor:
                return model.occupancy(x_n, volume.detach()).logit

            candidates = deformer.find_roots(
                x_d[:, search], subject, max_steps=self.config.broyden_steps, exact_init_jacobian=True
            )
            choice = deformer.choose_roots(candidates, subject, logits)
            x_c[:, search], valid[:, search] = choice.x_c, choice.valid
        x_grad, jac_inv = deformer.implicit_correction(x_c, x_d, subject, with_jac_inv=True)
        keep = valid[0]
        cache.x_c[idx[keep]] = x_c[0, keep]
        cache.jac_inv[idx[keep]] = jac_inv[keep]
        cache.known[idx] = keep
        out = model.occupancy(model.neutral(x_grad, subject.betas), volume)
        logit = torch.where(valid, out.logit, torch.full_like(out.logit, VAL_PAD))
        labels = self.t.occ_labels[idx][None]
        bce = F.binary_cross_entropy_with_logits(logit, labels, reduction="none")
        with torch.no_grad():
            correct = ((logit > 0).float() == labels) & valid
            accuracy = float(correct.sum() / valid.sum().clamp_min(1))
        return _masked_mean(bce, valid), accuracy

    @torch.no_grad()
    def surface(self, idx: torch.Tensor, z_shape: torch.Tensor, subject: Subject) -> _Surface:
        model = self.model
        volume = model.feature_volume(z_shape)
        occ = model.deformed_occupancy(
            self.t.surface_points[idx][None], subject, volume, max_steps=model.preset.roots.max_steps_fine
        )
        weights = model.deformer.bases(occ.x_n).weights
        return _Surface(
            occ.x_n,
            occ.feature,
            weights,
            occ.valid,
            self.t.surface_normals[idx][None],
            self.t.surface_colors[idx][None],
        )

    def appearance_loss(
        self, s: _Surface, z_detail: torch.Tensor, z_color: torch.Tensor, subject: Subject
    ) -> tuple[torch.Tensor, torch.Tensor]:
        nrm = self.model.normal(s.x_n, z_detail, s.feature)
        normal_d = self.model.deformer.deform_normals(nrm.normal, s.weights, subject)
        rgb = self.model.color(s.x_n, z_color, subject.thetas, s.feature, nrm.feature)
        normal = _masked_mean(1.0 - (normal_d * s.normals).sum(dim=-1), s.valid)
        color = _masked_mean((rgb - s.colors).pow(2).sum(dim=-1), s.valid)
        return normal, color

    @torch.no_grad()
    def evaluate(self, codes: LatentCodes, betas: torch.Tensor, expression: torch.Tensor, pose: torch.Tensor) -> dict:
        subject = self.subject(betas, expression, pose)
        occ, accuracy = self.occupancy_loss(self.eval_occ, codes.z_shape, subject, grad=False)
        s = self.surface(self.eval_surf, codes.z_shape, subject)
        normal, color = self.appearance_loss(s, codes.z_detail, codes.z_color, subject)
        return {
            "occupancy": float(occ),
            "occ_accuracy": accuracy,
            "normal": float(normal),
            "color": float(color),
            "surface_valid": float(s.valid.float().mean()),
        }

    def draw(self, n: int, lo: int, hi: int) -> torch.Tensor:
        return torch.from_numpy(self.rng.integers(lo, hi, size=n)).to(self.device)


def fit_scan(
    model: GANHead,
    target: FitTarget,
    init: LatentCodes,
    config: FitConfig = FitConfig(),
    progress: ProgressFn | None = None,
) -> FitResult:
    """Fit codes (and β, θ, ψ) of a frozen GANHead to one scan's samples.

    Args:
        model: the trained model (its parameters are not changed).
        target: the scan's samples and initial FLAME-layout fit (model frame).
        init: (1, n) initial codes, e.g. the trained codes' mean.
        config: settings.
        progress: called as ``progress(done, total, row)`` after every step.

    Returns:
        `FitResult` (CPU tensors).
    """
    was_training = model.training
    flags = [p.requires_grad for p in model.parameters()]
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    try:
        return _fit(model, target, init, config, progress)
    finally:
        for p, flag in zip(model.parameters(), flags, strict=True):
            p.requires_grad_(flag)
        model.train(was_training)


def _fit(
    model: GANHead, target: FitTarget, init: LatentCodes, config: FitConfig, progress: ProgressFn | None
) -> FitResult:
    fitter = _Fitter(model, target, config)
    dev = fitter.device
    t = fitter.t
    z_shape = init.z_shape.detach().clone().to(dev).requires_grad_(True)
    z_detail = init.z_detail.detach().clone().to(dev).requires_grad_(True)
    z_color = init.z_color.detach().clone().to(dev).requires_grad_(True)
    b0, e0, p0 = t.betas[None], t.expression[None], t.pose[None]
    betas = b0.clone().requires_grad_(config.optimize_flame)
    expression = e0.clone().requires_grad_(config.optimize_flame)
    pose = p0.clone().requires_grad_(config.optimize_flame)
    before = fitter.evaluate(LatentCodes(z_shape, z_detail, z_color), betas, expression, pose)
    history: list[dict[str, float]] = []
    total = config.steps_geometry + config.steps_appearance
    n_near = t.n_near

    groups = [{"params": [z_shape], "lr": config.lr_codes}]
    if config.optimize_flame:
        groups.append({"params": [betas, expression, pose], "lr": config.lr_flame})
    opt = torch.optim.Adam(groups)
    for step in range(config.steps_geometry):
        idx = torch.cat([fitter.draw(config.near, 0, n_near), fitter.draw(config.uniform, n_near, 2 * n_near)])
        subject = fitter.subject(betas, expression, pose)
        if config.warm_roots:
            occ, accuracy = fitter.occupancy_loss_warm(idx, z_shape, subject)
        else:
            occ, accuracy = fitter.occupancy_loss(idx, z_shape, subject, grad=True)
        reg = 2 * config.reg * z_shape.pow(2).mean()
        prior = (betas - b0).pow(2).mean() + (expression - e0).pow(2).mean() + (pose - p0).pow(2).mean()
        loss = occ + reg + config.flame_prior * prior
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        row = {"phase": 1, "step": step + 1, "loss": loss.item(), "occupancy": occ.item(), "occ_accuracy": accuracy}
        history.append(row)
        if progress is not None:
            progress(step + 1, total, row)

    codes_geo = (z_shape.detach(), betas.detach(), expression.detach(), pose.detach())
    subject = fitter.subject(*codes_geo[1:]).detached()
    pool = fitter.surface(fitter.pool, codes_geo[0], subject)
    opt2 = torch.optim.Adam([z_detail, z_color], lr=config.lr_codes)
    n_pool = int(pool.x_n.shape[1])
    for step in range(config.steps_appearance):
        pick = fitter.draw(min(config.surface, n_pool), 0, n_pool)
        s = _Surface(*(getattr(pool, f)[:, pick] for f in ("x_n", "feature", "weights", "valid", "normals", "colors")))
        normal, color = fitter.appearance_loss(s, z_detail, z_color, subject)
        reg = config.reg * (z_detail.pow(2).mean() + z_color.pow(2).mean())
        loss = normal + color + reg
        opt2.zero_grad(set_to_none=True)
        loss.backward()
        opt2.step()
        row = {"phase": 2, "step": step + 1, "loss": loss.item(), "normal": normal.item(), "color": color.item()}
        history.append(row)
        if progress is not None:
            progress(config.steps_geometry + step + 1, total, row)

    codes = LatentCodes(z_shape.detach(), z_detail.detach(), z_color.detach())
    after = fitter.evaluate(codes, *codes_geo[1:])
    cpu = LatentCodes(*(c.cpu() for c in (codes.z_shape, codes.z_detail, codes.z_color)))
    return FitResult(
        codes=cpu,
        betas=codes_geo[1].cpu(),
        expression=codes_geo[2].cpu(),
        pose=codes_geo[3].cpu(),
        before=before,
        after=after,
        history=history,
    )


FIT_KEYS = (
    "occ_points",
    "occ_labels",
    "surface_points",
    "surface_normals",
    "surface_colors",
    "betas",
    "expression",
    "pose",
)


def fit_target_from_arrays(arrays: dict[str, np.ndarray], frame: ModelFrame, where: str = "scan") -> FitTarget:
    """A `pipeline.model.fitting.FitTarget` from one prepared scan's arrays (metres → model frame).

    Args:
        arrays: the ``<id>.npz`` arrays of `pipeline.data.prepare` (at least `FIT_KEYS`).
        frame: the model frame of the checkpoint being fitted.
        where: names the source in errors.

    Raises:
        UserError: a missing key or a wrong shape.
    """
    missing = [k for k in FIT_KEYS if k not in arrays]
    if missing:
        raise UserError(f"{where}: missing prepared key(s) {', '.join(missing)}")
    occ = np.asarray(arrays["occ_points"], np.float32)
    surf = np.asarray(arrays["surface_points"], np.float32)
    if occ.ndim != 2 or occ.shape[1] != 3 or len(occ) % 2 or arrays["occ_labels"].shape != (len(occ),):
        raise UserError(f"{where}: occ_points / occ_labels: expected (2N, 3) and (2N,), got {occ.shape}")
    for key in ("surface_normals", "surface_colors"):
        if arrays[key].shape != surf.shape:
            raise UserError(f"{where}: {key}: expected shape {surf.shape}, got {arrays[key].shape}")
    for key, size in (("betas", 100), ("expression", 50), ("pose", 15)):
        if arrays[key].shape != (size,):
            raise UserError(f"{where}: {key}: expected shape ({size},), got {arrays[key].shape}")

    def t(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))

    return FitTarget(
        occ_points=t(frame.to_model(occ)),
        occ_labels=t(arrays["occ_labels"]),
        surface_points=t(frame.to_model(surf)),
        surface_normals=t(arrays["surface_normals"]),
        surface_colors=t(2.0 * np.asarray(arrays["surface_colors"], np.float32) - 1.0),
        betas=t(arrays["betas"]),
        expression=t(arrays["expression"]),
        pose=t(arrays["pose"]),
    )
