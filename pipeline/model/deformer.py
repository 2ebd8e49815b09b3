"""GANHead's deformer: learned forward skinning and its inversion by root finding.

Frames (docs/model.md §4.1, §4.4; docs/architecture.md §5):
- **metres**: the head model's frame (Y up, face towards +Z);
- **model frame**: ``x = MODEL_SCALE · (x_metres − origin)``, GANHead's FLAME ×6, centred on the
  template's bounding box so the head fills the generator's [−1, 1]³ (GANHead centres z only,
  which suffices for FLAME's own template; centring all axes also fits other head models);
- **canonical-with-β** points x_c: the subject's FLAME in the canonical pose (jaw open 0.2 rad,
  ψ = 0); **neutral** points x_n = x_c + D(x_c, β), where G, N, T and C live;
- **deformed** points x_d: the subject posed with (θ, ψ).

Forward map (docs/model.md §3.1), with W, E, P = C(x_n) and A_c, A the canonical and target bone transforms:
``x_d = (Σ W_j A_j) · ((Σ W_j A_c,j)⁻¹ x_c + E ψ + Pᵀ (f(θ) − f(θ_c)))``; it is the identity in the
canonical pose with ψ = 0. Deformed-space queries invert it by Broyden from the 5 bone-wise
initial guesses x_i = A_c,i A_i⁻¹ x_d (docs/model.md §3.2), keep the max-occupancy converged candidate, and get
gradients by implicit differentiation: x_c = x* − J⁻¹(x*) · (f(x*) − sg f(x*) − (x_d − sg x_d)).
Every function here expects model-frame points.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from pipeline.model.broyden import BroydenResult, broyden
from pipeline.model.flame import FlameLayer, canonical_pose
from pipeline.model.head_model import HeadModel
from pipeline.model.networks import Bases, BasesNetwork, DeshapeNetwork
from pipeline.model.presets import N_BETAS, N_EXPRESSION, POSE_DIM, Preset, RootFindingSpec

MODEL_SCALE = 6.0  # GANHead multiplies FLAME geometry by 6 (docs/model.md §4.1)
VAL_PAD = -1000.0  # occupancy logit given to candidates without a converged root

OccupancyFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class ModelFrame:
    """The model frame: ``x_model = scale · (x_metres − origin)``.

    Attributes:
        scale: metres → model units (`MODEL_SCALE`).
        origin: (3,) metres, the head model's point that becomes the model frame's origin.
    """

    scale: float = MODEL_SCALE
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def for_head_model(cls, model: HeadModel, scale: float = MODEL_SCALE) -> ModelFrame:
        """The frame centred on the bounding-box centre of ``model.v_template`` (metres)."""
        lo, hi = model.v_template.min(axis=0), model.v_template.max(axis=0)
        centre = 0.5 * (lo.astype(np.float64) + hi.astype(np.float64))
        return cls(scale=float(scale), origin=(float(centre[0]), float(centre[1]), float(centre[2])))

    def to_model(self, points_m: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """(..., 3) metres → (..., 3) model frame; numpy or torch in, same type out."""
        return (points_m - self._origin_like(points_m)) * self.scale

    def to_metres(self, points: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        """(..., 3) model frame → (..., 3) metres; numpy or torch in, same type out."""
        return points / self.scale + self._origin_like(points)

    def _origin_like(self, points: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
        if isinstance(points, torch.Tensor):
            return torch.tensor(self.origin, dtype=points.dtype, device=points.device)
        return np.asarray(self.origin, dtype=points.dtype)


def head_model_in_frame(model: HeadModel, frame: ModelFrame) -> HeadModel:
    """The head model with template, shape and pose bases mapped into the model frame.

    Its LBS equals the metric model's mapped by ``frame`` whenever the joint regressor's rows
    sum to 1 (true for FLAME), because joints are then affine in the vertices.
    """
    origin = np.asarray(frame.origin, np.float32)
    return dataclasses.replace(
        model,
        v_template=((model.v_template - origin) * frame.scale).astype(np.float32),
        shapedirs=(model.shapedirs * frame.scale).astype(np.float32),
        posedirs=(model.posedirs * frame.scale).astype(np.float32),
    )


@dataclass
class Subject:
    """One batch of subjects: FLAME parameters and the derived bone transforms (model frame).

    Attributes:
        betas: (B, 100) identity β.
        expression: (B, 50) target expression ψ.
        pose: (B, 15) target pose θ, axis-angle radians, [root, neck, jaw, left_eye, right_eye].
        canonical_transforms: (B, 5, 4, 4) rest-to-canonical-pose transforms A_c(β).
        canonical_pose_feature: (B, 36) pose feature of the canonical pose.
        transforms: (B, 5, 4, 4) rest-to-target transforms A(θ, β, ψ).
        pose_feature: (B, 36) pose feature of θ.
    """

    betas: torch.Tensor
    expression: torch.Tensor
    pose: torch.Tensor
    canonical_transforms: torch.Tensor
    canonical_pose_feature: torch.Tensor
    transforms: torch.Tensor
    pose_feature: torch.Tensor

    @property
    def batch(self) -> int:
        return int(self.betas.shape[0])

    @property
    def thetas(self) -> torch.Tensor:
        """(B, 65) T's pose condition: θ (15, raw radians) ⊕ ψ (50)."""
        return torch.cat([self.pose, self.expression], dim=-1)

    def detached(self) -> Subject:
        """The same subject cut from the autograd graph."""
        return Subject(**{f.name: getattr(self, f.name).detach() for f in dataclasses.fields(self)})


@dataclass
class RootCandidates:
    """All Broyden candidates of a deformed-space query.

    Attributes:
        x_c: (B, N, I, 3) canonical-with-β candidates, one per initial bone.
        converged: (B, N, I) bool, residual norm < cvg_thresh.
        residual_norm: (B, N, I) best ‖f(x_c) − x_d‖, model units.
        steps: Broyden steps taken.
    """

    x_c: torch.Tensor
    converged: torch.Tensor
    residual_norm: torch.Tensor
    steps: int


@dataclass
class RootChoice:
    """The candidate kept per point.

    Attributes:
        x_c: (B, N, 3) canonical-with-β point of the chosen candidate (detached).
        valid: (B, N) bool, some candidate converged.
        index: (B, N) int64 index of the chosen candidate (0 when none converged).
        logit: (B, N) its occupancy logit, `VAL_PAD` when not valid.
    """

    x_c: torch.Tensor
    valid: torch.Tensor
    index: torch.Tensor
    logit: torch.Tensor


def select_max_occupancy(x_c: torch.Tensor, converged: torch.Tensor, logits: torch.Tensor) -> RootChoice:
    """Keep, per point, the converged candidate of highest occupancy (docs/model.md §3.2).

    Args:
        x_c: (B, N, I, 3) candidates.
        converged: (B, N, I) bool.
        logits: (B, N, I) occupancy logits of the candidates.

    Returns:
        `RootChoice`; non-converged candidates count as `VAL_PAD`.
    """
    padded = torch.where(converged, logits, torch.full_like(logits, VAL_PAD))
    logit, index = padded.max(dim=-1)
    chosen = torch.gather(x_c, 2, index[:, :, None, None].expand(-1, -1, 1, 3))[:, :, 0]
    valid = torch.gather(converged, 2, index[:, :, None])[:, :, 0]
    return RootChoice(x_c=chosen, valid=valid, index=index, logit=torch.where(valid, logit, VAL_PAD))


@dataclass
class Correspondence:
    """Canonical correspondences of deformed points.

    Attributes:
        x_c: (B, N, 3) canonical-with-β points; carries the implicit gradient when requested.
        valid: (B, N) bool, a root converged.
        index: (B, N) int64 chosen candidate.
        candidates: all candidates.
    """

    x_c: torch.Tensor
    valid: torch.Tensor
    index: torch.Tensor
    candidates: RootCandidates


def _flat(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, N, 3) → (B·N, 3) points and (B·N,) batch indices."""
    batch, n = points.shape[:2]
    index = torch.arange(batch, device=points.device).repeat_interleave(n)
    return points.reshape(batch * n, 3), index


def _blend(weights: torch.Tensor, transforms: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(M, 5) weights, (B, 5, 4, 4) transforms, (M,) batch index → (M, 4, 4) Σ_j W_j A_j."""
    per_point = transforms.reshape(transforms.shape[0], transforms.shape[1], 16)[index]
    return (weights[:, :, None] * per_point).sum(dim=1).reshape(-1, 4, 4)


def _safe_inverse(matrices: torch.Tensor) -> torch.Tensor:
    """Batched inverse; singular matrices get the identity."""
    inverse, info = torch.linalg.inv_ex(matrices)
    eye = torch.eye(matrices.shape[-1], dtype=matrices.dtype, device=matrices.device).expand_as(matrices)
    return torch.where((info == 0)[:, None, None], inverse, eye)


class Deformer(nn.Module):
    """FLAME in the model frame (non-persistent buffers) + the learned fields D and C.

    The state dict holds only D's and C's weights; the head model is rebuilt from the
    `HeadModel`, so a checkpoint must record which head model it was trained with.
    """

    def __init__(self, head_model: HeadModel, preset: Preset, frame: ModelFrame | None = None) -> None:
        super().__init__()
        self.frame = frame if frame is not None else ModelFrame.for_head_model(head_model)
        self.flame = FlameLayer(head_model_in_frame(head_model, self.frame), n_shape=N_BETAS, n_expression=N_EXPRESSION)
        for name, buffer in list(self.flame.named_buffers(recurse=False)):
            self.flame.register_buffer(name, buffer, persistent=False)
        self.deshape_net = DeshapeNetwork(preset.deshape)
        self.bases_net = BasesNetwork(preset.bases, preset.soft_blend)
        self.roots: RootFindingSpec = preset.roots

    # ----------------------------------------------------------------- subjects and fields
    def subject(
        self, betas: torch.Tensor, expression: torch.Tensor | None = None, pose: torch.Tensor | None = None
    ) -> Subject:
        """Bone transforms of the canonical and the target pose.

        Args:
            betas: (B, 100) identity β.
            expression: (B, 50) target ψ; None = 0.
            pose: (B, 15) target θ, radians; None = the canonical pose (jaw 0.2 rad).

        Returns:
            `Subject` (differentiable in β, ψ, θ).
        """
        ref = self.flame.v_template
        batch = betas.shape[0]
        canon = canonical_pose(batch, ref.dtype).to(ref.device)
        if expression is None:
            expression = torch.zeros(batch, N_EXPRESSION, dtype=ref.dtype, device=ref.device)
        if pose is None:
            pose = canon
        if pose.shape[-1] != POSE_DIM:
            raise ValueError(f"pose of width {pose.shape[-1]}, expected {POSE_DIM}")
        rest = self.flame(betas, torch.zeros_like(expression), canon)
        target = self.flame(betas, expression, pose)
        return Subject(
            betas=betas,
            expression=expression,
            pose=pose,
            canonical_transforms=rest.transforms,
            canonical_pose_feature=rest.pose_feature,
            transforms=target.transforms,
            pose_feature=target.pose_feature,
        )

    def neutral(self, x_c: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) canonical-with-β points, (B, 100) β → (B, N, 3) neutral points x_n."""
        return self.deshape_net(x_c, betas[:, None, :])

    def bases(self, x_n: torch.Tensor) -> Bases:
        """(..., 3) neutral points → W (..., 5), P (..., 36, 3), E (..., 3, 50)."""
        return self.bases_net(x_n)

    # ------------------------------------------------------------------------ forward map
    def _map_flat(
        self,
        x_c: torch.Tensor,
        index: torch.Tensor,
        subject: Subject,
        deshape_term: torch.Tensor,
        weights: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(M, 3) x_c, (M,) batch index → x_d (M, 3), blended T_c and T_d (M, 4, 4); (M, 5) ``weights`` replace W."""
        x_n = self.deshape_net(x_c, cond_term=deshape_term[index])
        bases = self.bases_net(x_n)
        w = bases.weights if weights is None else weights.to(bases.weights)
        t_c = _blend(w, subject.canonical_transforms, index)
        t_d = _blend(w, subject.transforms, index)
        rest, _ = torch.linalg.solve_ex(t_c[:, :3, :3], x_c - t_c[:, :3, 3])
        d_feature = (subject.pose_feature - subject.canonical_pose_feature)[index]
        offsets = torch.einsum("mkl,ml->mk", bases.expr_dirs, subject.expression[index])
        offsets = offsets + torch.einsum("mik,mi->mk", bases.pose_dirs, d_feature)
        posed = rest + offsets
        x_d = torch.bmm(t_d[:, :3, :3], posed[:, :, None])[:, :, 0] + t_d[:, :3, 3]
        return x_d, t_c, t_d

    def _jacobian_flat(
        self, x_c: torch.Tensor, index: torch.Tensor, subject: Subject, deshape_term: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """f and its per-point Jacobian ∂f/∂x_c (M, 3, 3) by three backward passes."""
        with torch.enable_grad():
            x = x_c.detach().requires_grad_(True)
            y = self._map_flat(x, index, subject, deshape_term)[0]
            rows = [torch.autograd.grad(y[:, k].sum(), x, retain_graph=True)[0] for k in range(3)]
        return y, torch.stack(rows, dim=1)

    def deform(self, x_c: torch.Tensor, subject: Subject, weights: torch.Tensor | None = None) -> torch.Tensor:
        """The forward map f: (B, N, 3) canonical-with-β points → (B, N, 3) deformed points.

        ``weights`` (B, N, 5), when given, replace C's skin weights (e.g. an asset's exported ones).
        """
        flat, index = _flat(x_c)
        w = None if weights is None else weights.reshape(-1, weights.shape[-1])
        x_d = self._map_flat(flat, index, subject, self.deshape_net.condition(subject.betas), w)[0]
        return x_d.reshape(x_c.shape)

    def jacobian(self, x_c: torch.Tensor, subject: Subject) -> torch.Tensor:
        """(B, N, 3) x_c → (B, N, 3, 3) ∂x_d/∂x_c (row k = gradient of x_d[k]); no graph kept."""
        return self.deform_with_jacobian(x_c, subject)[1]

    def deform_with_jacobian(self, x_c: torch.Tensor, subject: Subject) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3) x_c → the deformed points (B, N, 3) and ∂x_d/∂x_c (B, N, 3, 3); no graph kept."""
        flat, index = _flat(x_c)
        term = self.deshape_net.condition(subject.betas.detach()).detach()
        y, jac = self._jacobian_flat(flat, index, subject.detached(), term)
        return y.detach().reshape(x_c.shape), jac.reshape(*x_c.shape, 3)

    def deform_normals(self, normals: torch.Tensor, weights: torch.Tensor, subject: Subject) -> torch.Tensor:
        """Skin canonical normals: n_d ∝ (R_d R_c⁻¹)⁻ᵀ n with blended rotations R = Σ W_j A_j[:3, :3].

        Unlike the reference (docs/model.md §3.4, §9.5) this also undoes the canonical jaw rotation;
        the correctives' derivatives are still ignored.

        Args:
            normals: (B, N, 3) canonical normals.
            weights: (B, N, 5) LBS weights at the points.
            subject: the target pose.

        Returns:
            (B, N, 3) unit normals in deformed space.
        """
        flat_w = weights.reshape(-1, weights.shape[-1])
        index = torch.arange(normals.shape[0], device=normals.device).repeat_interleave(normals.shape[1])
        r_c = _blend(flat_w, subject.canonical_transforms, index)[:, :3, :3]
        r_d = _blend(flat_w, subject.transforms, index)[:, :3, :3]
        tmp = torch.bmm(r_c.transpose(1, 2), normals.reshape(-1, 3, 1))
        out, _ = torch.linalg.solve_ex(r_d.transpose(1, 2), tmp[:, :, 0])
        return torch.nn.functional.normalize(out, dim=-1).reshape(normals.shape)

    # ---------------------------------------------------------------- correspondence search
    @torch.no_grad()
    def initial_guesses(self, x_d: torch.Tensor, subject: Subject) -> torch.Tensor:
        """(B, N, 3) deformed points → (B, N, I, 3) bone-wise guesses A_c,i A_i⁻¹ x_d."""
        bones = list(self.roots.init_bones)
        rel = subject.canonical_transforms[:, bones] @ torch.linalg.inv(subject.transforms[:, bones])
        return torch.einsum("biuv,bnv->bniu", rel[:, :, :3, :3], x_d) + rel[:, None, :, :3, 3]

    @torch.no_grad()
    def find_roots(
        self,
        x_d: torch.Tensor,
        subject: Subject,
        max_steps: int | None = None,
        exact_init_jacobian: bool = False,
        cvg_thresh: float | None = None,
    ) -> RootCandidates:
        """Broyden from every bone-wise guess, without autograd.

        Args:
            x_d: (B, N, 3) deformed points, model frame.
            subject: target pose and shape.
            max_steps: Broyden steps; None = ``roots.max_steps`` (50).
            exact_init_jacobian: start from the exact J⁻¹ (autograd, the reference's training
                mode) instead of the LBS estimate (R_d R_c⁻¹)⁻¹ with W from C at the guess.
            cvg_thresh: convergence threshold; None = ``roots.cvg_thresh`` (1e-5).

        Returns:
            `RootCandidates` of shape (B, N, I).
        """
        sub = subject.detached()
        batch, n = x_d.shape[:2]
        guesses = self.initial_guesses(x_d, sub)
        n_init = guesses.shape[2]
        x_init, index = _flat(guesses.reshape(batch, n * n_init, 3))
        target = x_d[:, :, None, :].expand(-1, -1, n_init, -1).reshape(-1, 3)
        term = self.deshape_net.condition(sub.betas)
        if exact_init_jacobian:
            jac_inv = _safe_inverse(self._jacobian_flat(x_init, index, sub, term)[1])
        else:
            _, t_c, t_d = self._map_flat(x_init, index, sub, term)
            jac_inv = torch.bmm(t_c[:, :3, :3], _safe_inverse(t_d[:, :3, :3]))
        result = self._broyden(
            target,
            sub,
            term,
            x_init,
            index,
            jac_inv,
            self.roots.max_steps if max_steps is None else max_steps,
            self.roots.cvg_thresh if cvg_thresh is None else cvg_thresh,
        )
        shape = (batch, n, n_init)
        return RootCandidates(
            x_c=result.x.reshape(*shape, 3),
            converged=result.converged.reshape(shape),
            residual_norm=result.residual_norm.reshape(shape),
            steps=result.steps,
        )

    @torch.no_grad()
    def choose_roots(self, candidates: RootCandidates, subject: Subject, occupancy_fn: OccupancyFn) -> RootChoice:
        """Evaluate occupancy at every candidate (through D) and keep the best converged one.

        Args:
            candidates: from `find_roots`.
            subject: gives β for D.
            occupancy_fn: (B, M, 3) neutral points → (B, M) occupancy logits.
        """
        batch, n, n_init = candidates.converged.shape
        x_n = self.neutral(candidates.x_c.reshape(batch, n * n_init, 3), subject.betas.detach())
        logits = occupancy_fn(x_n).reshape(batch, n, n_init)
        return select_max_occupancy(candidates.x_c, candidates.converged, logits)

    def implicit_correction(
        self, x_root: torch.Tensor, x_d: torch.Tensor, subject: Subject, *, with_jac_inv: bool = False
    ) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Attach implicit-function gradients to roots of f(x_c) = x_d (value unchanged).

        x_c = x* − sg(J⁻¹(x*)) · (f(x*) − sg f(x*) − (x_d − sg x_d)), so ∂x_c/∂φ = −J⁻¹ ∂f/∂φ for
        every parameter φ of D, C, β, θ, ψ, and ∂x_c/∂x_d = J⁻¹.

        Args:
            x_root: (B, N, 3) roots (detached).
            x_d: (B, N, 3) the deformed points they solve for.
            subject: the (differentiable) subject.
            with_jac_inv: also return J⁻¹(x*) (B·N, 3, 3), detached (a warm start for the next search).

        Returns:
            (B, N, 3) canonical-with-β points carrying the gradient (and J⁻¹ when asked for).
        """
        flat, index = _flat(x_root.detach())
        term = self.deshape_net.condition(subject.betas)
        y, jac = self._jacobian_flat(flat, index, subject, term)
        jac_inv = _safe_inverse(jac.detach())
        x_d_flat = x_d.reshape(-1, 3)
        delta = (y - y.detach()) - (x_d_flat - x_d_flat.detach())
        x_c = flat - torch.bmm(jac_inv, delta[:, :, None])[:, :, 0]
        return (x_c.reshape(x_root.shape), jac_inv) if with_jac_inv else x_c.reshape(x_root.shape)

    @torch.no_grad()
    def refine_roots(
        self, x_d: torch.Tensor, subject: Subject, x_init: torch.Tensor, jac_inv: torch.Tensor, max_steps: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Broyden from one given guess per point (a root found for nearby parameters), no other candidates.

        Args:
            x_d: (1, N, 3) deformed points, model frame.
            subject: target pose and shape (one subject).
            x_init: (N, 3) canonical-with-β guesses.
            jac_inv: (N, 3, 3) inverse Jacobians of the forward map at the guesses.
            max_steps: Broyden steps.

        Returns:
            (1, N, 3) roots and (1, N) bool converged.
        """
        sub = subject.detached()
        target = x_d.reshape(-1, 3)
        index = torch.zeros(len(target), dtype=torch.long, device=target.device)
        term = self.deshape_net.condition(sub.betas)
        result = self._broyden(target, sub, term, x_init, index, jac_inv, max_steps, self.roots.cvg_thresh)
        return result.x[None], result.converged[None]

    def _broyden(
        self,
        target: torch.Tensor,
        sub: Subject,
        term: torch.Tensor,
        x_init: torch.Tensor,
        index: torch.Tensor,
        jac_inv: torch.Tensor,
        max_steps: int,
        cvg_thresh: float,
    ) -> BroydenResult:
        """Broyden on the flat forward map: (M, 3) guesses of subject ``index`` towards (M, 3) ``target``."""

        def residual(x: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
            return self._map_flat(x, index[ids], sub, term)[0] - target[ids]

        return broyden(
            residual,
            x_init,
            jac_inv,
            max_steps=max_steps,
            cvg_thresh=cvg_thresh,
            dvg_thresh=self.roots.dvg_thresh,
            eps=self.roots.eps,
        )

    def correspondences(
        self,
        x_d: torch.Tensor,
        subject: Subject,
        occupancy_fn: OccupancyFn,
        max_steps: int | None = None,
        exact_init_jacobian: bool = False,
        implicit_grad: bool = False,
    ) -> Correspondence:
        """Canonical correspondences of deformed points: Broyden, max-occupancy choice, gradient.

        Args:
            x_d: (B, N, 3) deformed points, model frame.
            subject: target pose and shape.
            occupancy_fn: (B, M, 3) neutral points → (B, M) logits (called without autograd).
            max_steps: Broyden steps; None = ``roots.max_steps``.
            exact_init_jacobian: see `find_roots`.
            implicit_grad: attach the implicit-differentiation gradient (training and fitting).

        Returns:
            `Correspondence`.
        """
        candidates = self.find_roots(x_d, subject, max_steps=max_steps, exact_init_jacobian=exact_init_jacobian)
        choice = self.choose_roots(candidates, subject, occupancy_fn)
        x_c = self.implicit_correction(choice.x_c, x_d, subject) if implicit_grad else choice.x_c
        return Correspondence(x_c=x_c, valid=choice.valid, index=choice.index, candidates=candidates)
