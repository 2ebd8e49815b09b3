"""Random and explicit FLAME parameters for the head model (numpy; no torch needed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_SHAPE = 100
N_EXPRESSION = 50
POSE_DIM = 15
JAW_X = 6  # index of the jaw's x rotation in the 15-d pose


@dataclass(frozen=True)
class HeadParams:
    """FLAME parameters of one head.

    Attributes:
        betas: (100,) float32 identity coefficients, β ~ N(0, I) is a plausible head.
        expression: (50,) float32 expression coefficients ψ.
        pose: (15,) float32 axis-angle radians, joints [root, neck, jaw, left_eye, right_eye].
    """

    betas: np.ndarray
    expression: np.ndarray
    pose: np.ndarray


def make_head_params(
    betas_seed: int | None = None,
    expression_seed: int | None = None,
    jaw: float = 0.0,
    betas_scale: float = 1.0,
    expression_scale: float = 1.0,
) -> HeadParams:
    """Parameters from seeds: ``None`` gives zeros (the template / neutral face).

    Args:
        betas_seed: seed of β ~ N(0, betas_scale² I), or None for β = 0.
        expression_seed: seed of ψ ~ N(0, expression_scale² I), or None for ψ = 0.
        jaw: jaw opening about x, radians (positive opens the mouth).
    """
    betas = np.zeros(N_SHAPE, np.float32)
    expression = np.zeros(N_EXPRESSION, np.float32)
    if betas_seed is not None:
        betas = (np.random.default_rng(betas_seed).standard_normal(N_SHAPE) * betas_scale).astype(np.float32)
    if expression_seed is not None:
        rng = np.random.default_rng(expression_seed)
        expression = (rng.standard_normal(N_EXPRESSION) * expression_scale).astype(np.float32)
    pose = np.zeros(POSE_DIM, np.float32)
    pose[JAW_X] = jaw
    return HeadParams(betas, expression, pose)
