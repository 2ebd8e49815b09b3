"""GANHead's two training objectives (docs/model.md §5.2, §5.4).

Stage 1 (G, generator, C, D, z_shape), with the reference's weights:

- ``occupancy``: BCE-with-logits between the max-over-roots occupancy logit of the deformed
  points (implicit-differentiation gradients through the root) and the 0/1 labels, weight 1.
  Points without a converged root carry no gradient in the reference (logit −1000); here they
  are left out of the mean, and ``valid_fraction`` reports how many were kept.
- ``flame``: the LBS pseudo-GT loss, weight 1 overall: C at each point's neutral canonical
  correspondence (detached) against the W (5), P (36×3) and E (3×50) of the head-model vertex
  nearest the point (from the prepared cache), for points closer than GANHead's radius;
  ``(100 ΣSE(E) + 100 ΣSE(P) + 0.2 ΣSE(W)) / n_kept``. The reference searches the nearest
  vertex of the shaped FLAME from the *predicted* neutral point (docs/model.md §9.3); the cache's
  correspondence is found in the scan's own pose, which does not depend on the prediction.
- ``flame_template``: the same pseudo-GT sum at the neutral canonical template's own vertices (C at
  v_c(0) against each vertex's W, P, E), weight 1. Not in the reference, which reaches those
  targets only through the scans' correspondences; on a CPU budget of a few thousand steps that
  left the lower lip skinned to the head (jaw weight 0.2 instead of 0.9) and E with a relative
  error above 1, so the mouth did not open. This term costs one pass of C over the template.
- ``reg``: λ_reg = 1e-3 on mean(z_shape²), counted twice as in the reference (its reg_shape
  and reg_lbs are the same term).
- ``deshape``: λ_disp = 10 on MSE(D(v_c(β), β), v_c(0)) over all canonical head-model vertices.
- first epoch only (``bootstrap``): ``bone_occ`` (λ = 1), BCE(target inside) at 5 jittered points
  on each of the 4 non-root bones of the subject's canonical-with-β skeleton, queried through D
  with the same β (the reference builds them from β = 0 joints, docs/model.md §9.4); ``bone_w``
  (λ = 10), MSE of C's W at the 5 neutral joints (one-hot on themselves) and at the 4 child
  joints (one-hot on their parent).

Stage 2 (N, T, z_detail, z_color): ``normal`` = mean(1 − ⟨n_pred, n_gt⟩) with N's normal skinned
to the scan's pose, ``color`` = mean Σ_rgb (c_pred − c_gt)² (λ_color = 1), on 3D surface samples
queried through the frozen deformer (eval mode: LBS initial Jacobian, stage-2 Broyden steps);
``reg_detail`` = 1e-3·mean(z_detail²), ``reg_color`` = 1e-3·mean(z_color²). The reference's 2D
image losses need renders and cached pixel correspondences; they are not implemented.

Every loss function returns a `LossResult`; point tensors are in the model frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from pipeline.model.flame import canonical_pose
from pipeline.model.ganhead import GANHead
from pipeline.model.networks import Bases
from pipeline.training.dataset import Stage1Batch, Stage2Batch

BONE_POINTS = 5
BONE_JITTER = 0.1


@dataclass(frozen=True)
class Stage1Weights:
    """λ of each stage-1 term (docs/model.md §5.2, §5.7)."""

    occupancy: float = 1.0
    flame: float = 1.0
    flame_expression: float = 100.0
    flame_pose: float = 100.0
    flame_weights: float = 0.2
    flame_template: float = 1.0
    reg: float = 1e-3
    reg_copies: int = 2
    deshape: float = 10.0
    bone_occ: float = 1.0
    bone_w: float = 10.0
    parts: float = 0.2


@dataclass(frozen=True)
class Stage2Weights:
    """λ of each stage-2 term (docs/model.md §5.4, §5.7)."""

    normal: float = 1.0
    color: float = 1.0
    reg_detail: float = 1e-3
    reg_color: float = 1e-3


@dataclass
class LossResult:
    """One step's objective.

    Attributes:
        total: scalar tensor to back-propagate (the weighted sum of ``terms``).
        terms: unweighted value of every term (scalar tensors).
        metrics: extra numbers that are not optimised (valid fractions, accuracy).
    """

    total: torch.Tensor
    terms: dict[str, torch.Tensor]
    metrics: dict[str, float] = field(default_factory=dict)

    def row(self) -> dict[str, float]:
        """``{"loss": total, <term>: value, <metric>: value}`` as floats, for logs."""
        out = {"loss": float(self.total.detach())}
        out.update({k: float(v.detach()) for k, v in self.terms.items()})
        out.update(self.metrics)
        return out


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``values`` where ``mask``; 0 (still attached to the graph) when the mask is empty."""
    n = mask.sum()
    if int(n) == 0:
        return (values * 0.0).sum()
    return torch.where(mask, values, torch.zeros_like(values)).sum() / n


def _canonical_flame(model: GANHead, betas: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """FLAME in the canonical pose with ψ = 0: vertices (B, V, 3) and joints (B, 5, 3), model frame."""
    flame = model.deformer.flame
    pose = canonical_pose(betas.shape[0], betas.dtype).to(betas.device)
    out = flame(betas, None, pose)
    return out.vertices, out.joints


def pseudo_ground_truth(model: GANHead, vertex: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The head model's own W, P, E at vertices (model-frame units, as C predicts them).

    Args:
        model: the model (its FLAME layer holds the head model in the model frame).
        vertex: (...,) int64 vertex indices.

    Returns:
        W (..., 5), P (..., 36, 3), E (..., 3, 50).
    """
    flame = model.deformer.flame
    n_v = flame.n_vertices
    weights = flame.weights[vertex]
    pose_dirs = flame.posedirs.reshape(-1, n_v, 3).permute(1, 0, 2)[vertex]
    expr_dirs = flame.shapedirs[:, :, flame.n_shape :][vertex]
    return weights, pose_dirs, expr_dirs


def _bases_error(
    bases: Bases, gt_weights: torch.Tensor, gt_pose: torch.Tensor, gt_expr: torch.Tensor, weights: Stage1Weights
) -> torch.Tensor:
    """Per point ``100 ΣSE(E) + 100 ΣSE(P) + 0.2 ΣSE(W)`` (the reference's FlameLoss sum), shape (...,)."""
    return (
        weights.flame_expression * (bases.expr_dirs - gt_expr).pow(2).sum(dim=(-1, -2))
        + weights.flame_pose * (bases.pose_dirs - gt_pose).pow(2).sum(dim=(-1, -2))
        + weights.flame_weights * (bases.weights - gt_weights).pow(2).sum(dim=-1)
    )


def bone_points(joints: torch.Tensor, parents: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Points along the non-root bones: ``j_parent + t (j_child − j_parent)``.

    Args:
        joints: (B, 5, 3) joint positions.
        parents: (5,) int64 parent per joint (−1 for the root).
        t: (B, 4, K) positions along each bone of child joints 1..4, in [0, 1].

    Returns:
        (B, 4·K, 3) points.
    """
    child = joints[:, 1:]
    parent = joints[:, parents[1:]]
    pts = parent[:, :, None] + t[..., None] * (child - parent)[:, :, None]
    return pts.reshape(joints.shape[0], -1, 3)


def joint_weight_targets(joints: torch.Tensor, parents: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The 9 joint-weight supervision points of the reference (`PointOnBones.get_joints`).

    Args:
        joints: (5, 3) neutral canonical joints.
        parents: (5,) int64 parents.

    Returns:
        points (9, 3) and one-hot targets (9, 5): each joint on itself, then each child joint on its parent.
    """
    n = joints.shape[0]
    eye = torch.eye(n, dtype=joints.dtype, device=joints.device)
    children = torch.arange(1, n, device=joints.device)
    points = torch.cat([joints, joints[children]])
    targets = torch.cat([eye, eye[parents[1:]]])
    return points, targets


def stage1_losses(
    model: GANHead,
    batch: Stage1Batch,
    weights: Stage1Weights = Stage1Weights(),
    bootstrap: bool = False,
    max_steps: int | None = None,
    exact_init_jacobian: bool = True,
) -> LossResult:
    """The stage-1 objective of one batch.

    Args:
        model: the model (its codes are looked up by ``batch.index``).
        batch: occupancy samples in deformed space with labels and pseudo-GT.
        weights: λ per term.
        bootstrap: add the first-epoch bone terms.
        max_steps: Broyden steps (None = the preset's stage-1 value).
        exact_init_jacobian: start Broyden from the exact J⁻¹ (the reference's training mode).

    Returns:
        `LossResult` with terms occupancy, flame, flame_template, reg, deshape (+ bone_occ, bone_w).
    """
    codes = model.codes(batch.index)
    volume = model.feature_volume(codes.z_shape)
    subject = model.subject(batch.betas, batch.expression, batch.pose)
    out = model.deformed_occupancy(
        batch.points,
        subject,
        volume,
        max_steps=max_steps,
        exact_init_jacobian=exact_init_jacobian,
        implicit_grad=True,
    )
    valid = out.valid
    bce = F.binary_cross_entropy_with_logits(out.logit, batch.labels, reduction="none")
    terms: dict[str, torch.Tensor] = {"occupancy": _masked_mean(bce, valid)}
    labelled = valid & (batch.parts < model.preset.part_classes)
    if model.part_net is not None and weights.parts > 0:
        logits = model.part_logits(out.feature)
        target = batch.parts.clamp_max(logits.shape[-1] - 1).reshape(-1)
        ce = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), target, reduction="none").reshape(batch.parts.shape)
        terms["parts"] = _masked_mean(ce, labelled)

    keep = valid & batch.lbs_mask
    bases = model.deformer.bases(out.x_n.detach())
    gt_weights, gt_pose, gt_expr = pseudo_ground_truth(model, batch.lbs_vertex)
    terms["flame"] = _masked_mean(_bases_error(bases, gt_weights, gt_pose, gt_expr, weights), keep)
    terms["reg"] = weights.reg_copies * codes.z_shape.pow(2).mean()

    with torch.no_grad():
        v_c, joints_c = _canonical_flame(model, batch.betas)
        v_0, joints_0 = _canonical_flame(model, torch.zeros_like(batch.betas[:1]))
    if weights.flame_template > 0:
        every = torch.arange(v_0.shape[1], device=v_0.device)
        template_bases = model.deformer.bases(v_0[0])
        terms["flame_template"] = _bases_error(template_bases, *pseudo_ground_truth(model, every), weights).mean()
    terms["deshape"] = F.mse_loss(model.neutral(v_c, batch.betas), v_0.expand_as(v_c))

    parents = model.deformer.flame.parents
    if bootstrap:
        pts = bone_points(joints_c, parents, batch.bone_t)
        bone_logit = model.canonical_occupancy(pts, batch.betas, volume).logit
        terms["bone_occ"] = F.binary_cross_entropy_with_logits(bone_logit, torch.ones_like(bone_logit))
        jpts, targets = joint_weight_targets(joints_0[0], parents)
        terms["bone_w"] = F.mse_loss(model.deformer.bases(jpts).weights, targets)

    lam = {
        "occupancy": weights.occupancy,
        "flame": weights.flame,
        "flame_template": weights.flame_template,
        "reg": weights.reg,
        "deshape": weights.deshape,
        "bone_occ": weights.bone_occ,
        "bone_w": weights.bone_w,
        "parts": weights.parts,
    }
    total = sum(lam[k] * v for k, v in terms.items())
    with torch.no_grad():
        correct = ((out.logit > 0).float() == batch.labels) & valid
        metrics = {
            "valid_fraction": float(valid.float().mean()),
            "occ_accuracy": float(correct.sum() / valid.sum().clamp_min(1)),
            "lbs_points": float(keep.sum()),
            "broyden_steps": float(out.correspondence.candidates.steps),
        }
        if "parts" in terms:
            hit = (model.part_logits(out.feature).argmax(dim=-1) == batch.parts) & labelled
            metrics["part_accuracy"] = float(hit.sum() / labelled.sum().clamp_min(1))
    return LossResult(total=total, terms=terms, metrics=metrics)  # type: ignore[arg-type]


def stage2_losses(
    model: GANHead,
    batch: Stage2Batch,
    weights: Stage2Weights = Stage2Weights(),
    max_steps: int | None = None,
) -> LossResult:
    """The stage-2 objective of one batch (G, D, C and z_shape frozen).

    Args:
        model: the model.
        batch: surface samples in deformed space with normals and colours in [−1, 1].
        weights: λ per term.
        max_steps: Broyden steps (None = the preset's stage-2 value).

    Returns:
        `LossResult` with terms normal, color, reg_detail, reg_color.
    """
    codes = model.codes(batch.index)
    steps = model.preset.roots.max_steps_fine if max_steps is None else max_steps
    with torch.no_grad():
        volume = model.feature_volume(codes.z_shape.detach())
        subject = model.subject(batch.betas, batch.expression, batch.pose)
        occ = model.deformed_occupancy(batch.points, subject, volume, max_steps=steps)
        lbs = model.deformer.bases(occ.x_n).weights
    valid = occ.valid
    nrm = model.normal(occ.x_n, codes.z_detail, occ.feature)
    normal_d = model.deformer.deform_normals(nrm.normal, lbs, subject)
    rgb = model.color(occ.x_n, codes.z_color, subject.thetas, occ.feature, nrm.feature)
    terms = {
        "normal": _masked_mean(1.0 - (normal_d * batch.normals).sum(dim=-1), valid),
        "color": _masked_mean((rgb - batch.colors).pow(2).sum(dim=-1), valid),
        "reg_detail": codes.z_detail.pow(2).mean(),
        "reg_color": codes.z_color.pow(2).mean(),
    }
    lam = {
        "normal": weights.normal,
        "color": weights.color,
        "reg_detail": weights.reg_detail,
        "reg_color": weights.reg_color,
    }
    total = sum(lam[k] * v for k, v in terms.items())
    metrics = {"valid_fraction": float(valid.float().mean())}
    return LossResult(total=total, terms=terms, metrics=metrics)  # type: ignore[arg-type]
