"""Batched "good Broyden" root finding with per-point freezing (docs/model.md §3.2).

Each of M independent problems g_m(x) = 0 (x ∈ R^D) keeps its own inverse-Jacobian estimate.
A problem is frozen once its best residual norm falls below ``cvg_thresh`` (converged) or its
current residual norm reaches ``dvg_thresh`` (diverged); only the active problems are evaluated,
so the cost of a step shrinks as points converge. The best iterate is returned (a separate
copy, not an alias of the running iterate).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

ResidualFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class BroydenResult:
    """Result of `broyden`.

    Attributes:
        x: (M, D) best iterate per problem.
        residual_norm: (M,) its residual norm ‖g(x)‖₂.
        converged: (M,) bool, ``residual_norm < cvg_thresh``.
        steps: Broyden steps taken (0 when every problem converged at the initial guess).
    """

    x: torch.Tensor
    residual_norm: torch.Tensor
    converged: torch.Tensor
    steps: int


@torch.no_grad()
def broyden(
    residual_fn: ResidualFn,
    x_init: torch.Tensor,
    jac_inv_init: torch.Tensor,
    max_steps: int = 50,
    cvg_thresh: float = 1e-5,
    dvg_thresh: float = 1.0,
    eps: float = 1e-6,
) -> BroydenResult:
    """Solve g(x) = 0 for M independent problems.

    Update (Sherman-Morrison form of the good Broyden rank-1 update of J):
    ``J⁻¹ ← J⁻¹ + (Δx − J⁻¹Δg)(Δxᵀ J⁻¹) / (Δxᵀ J⁻¹ Δg)``, with ``eps`` pushed onto the
    denominator away from zero; step ``x ← x − J⁻¹ g``. Runs without autograd.

    Args:
        residual_fn: ``(x (K, D), ids (K,) int64) → g (K, D)``: the residuals of problems ``ids``
            at ``x``. Called with all problems first, then with the active ones.
        x_init: (M, D) initial guesses.
        jac_inv_init: (M, D, D) initial inverse Jacobians.
        max_steps: maximum number of Broyden steps.
        cvg_thresh: convergence threshold on the best residual norm.
        dvg_thresh: a problem whose residual norm reaches this after a step is frozen.
        eps: denominator guard.

    Returns:
        `BroydenResult`.
    """
    m = x_init.shape[0]
    x = x_init.detach().clone()
    jac_inv = jac_inv_init.detach().clone()
    all_ids = torch.arange(m, device=x.device)
    g = residual_fn(x, all_ids).detach().clone()
    best_x = x.clone()
    best_norm = torch.linalg.norm(g, dim=-1)
    best_norm = torch.where(torch.isfinite(best_norm), best_norm, torch.full_like(best_norm, float("inf")))
    active = best_norm >= cvg_thresh
    steps = 0
    for _ in range(max_steps):
        ids = active.nonzero().squeeze(1)
        if ids.numel() == 0:
            break
        steps += 1
        j_k = jac_inv[ids]
        g_k = g[ids]
        dx = -torch.bmm(j_k, g_k[:, :, None])[:, :, 0]
        x_k = x[ids] + dx
        g_new = residual_fn(x_k, ids).detach()
        dg = g_new - g_k
        x[ids] = x_k
        g[ids] = g_new
        norm = torch.linalg.norm(g_new, dim=-1)
        finite = torch.isfinite(norm)
        better = finite & (norm < best_norm[ids])
        best_x[ids[better]] = x_k[better]
        best_norm[ids[better]] = norm[better]
        still = finite & (best_norm[ids] >= cvg_thresh) & (norm < dvg_thresh)
        active[ids] = still
        # Rank-1 update of the inverse Jacobian for the problems that go on.
        keep = still.nonzero().squeeze(1)
        if keep.numel() == 0:
            continue
        j_keep, dx_keep, dg_keep = j_k[keep], dx[keep], dg[keep]
        v_t = torch.bmm(dx_keep[:, None, :], j_keep)[:, 0, :]  # Δxᵀ J⁻¹, (K, D)
        u = dx_keep - torch.bmm(j_keep, dg_keep[:, :, None])[:, :, 0]  # Δx − J⁻¹ Δg
        denom = (v_t * dg_keep).sum(dim=-1)
        denom = torch.where(denom >= 0, denom + eps, denom - eps)
        jac_inv[ids[keep]] = j_keep + u[:, :, None] * v_t[:, None, :] / denom[:, None, None]
    return BroydenResult(x=best_x, residual_norm=best_norm, converged=best_norm < cvg_thresh, steps=steps)
