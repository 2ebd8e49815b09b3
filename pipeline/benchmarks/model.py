"""Timings of the model's two hot paths, for ``ganhead bench``: never asserted by a test.

1. A canonical occupancy query: the feature volume of one z_shape, then G at 100k points.
2. A deformed-space correspondence search: Broyden from the 5 bone-wise guesses for 10k points
   (50k candidates, stage-1 ``max_steps``), then the max-occupancy choice through D and G.

The networks are freshly initialised. An untrained C predicts nearly constant LBS weights, which
makes the deformation almost affine and Broyden converge in 2 steps; to stand in for a trained C,
the bench multiplies C's weight-norm gains by ``bases_gain`` (spatially varying W, as in
tests/model/test_deformer.py) and gives the bases head small random weights (non-zero P, E).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import torch

from pipeline.errors import UserError
from pipeline.model.flame import CANONICAL_JAW
from pipeline.model.ganhead import GANHead
from pipeline.model.head_model import HeadModel, load_head_model
from pipeline.model.tiny_head import tiny_head_model


def _default_head_model() -> HeadModel:
    """The embedded head model, or the tiny test head while the embedded one is not built yet."""
    try:
        return load_head_model()
    except UserError:  # not built yet; the result names the source
        return tiny_head_model()


def _surface_points(model: GANHead, n: int, gen: torch.Generator) -> torch.Tensor:
    """(1, n, 3) points near the canonical template (model frame): vertices + N(0, 0.05²)."""
    verts = model.deformer.flame.v_template.detach().cpu()
    idx = torch.randint(0, verts.shape[0], (n,), generator=gen)
    return (verts[idx] + 0.05 * torch.randn(n, 3, generator=gen))[None]


def _timed(fn: Any) -> tuple[Any, float]:
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def _vary_bases(model: GANHead, gain: float, gen: torch.Generator) -> None:
    """Stand in for a trained C: scale its gains (varying W) and randomise the bases head a little."""
    net = model.bases_net
    for layer in net.mlp.layers:
        if hasattr(layer, "g"):
            layer.g.mul_(gain)
    net.head.weight.copy_(0.01 * torch.randn(net.head.weight.shape, generator=gen))
    net.head.bias.copy_(0.01 * torch.randn(net.head.bias.shape, generator=gen))


@torch.no_grad()
def _bench_preset(
    name: str, head: HeadModel, n_occupancy: int, n_roots: int, bases_gain: float, device: torch.device, seed: int
) -> dict:
    model = GANHead.from_preset(name, 1, head_model=head, seed=seed)
    gen = torch.Generator().manual_seed(seed)
    _vary_bases(model, bases_gain, gen)
    model = model.to(device).eval()
    z_shape = torch.randn(1, model.preset.dim_shape, generator=gen).to(device)
    model.feature_volume(z_shape)  # warm-up
    volume, volume_s = _timed(lambda: model.feature_volume(z_shape))
    x = (torch.rand(1, n_occupancy, 3, generator=gen) * 2 - 1).to(device)
    _, occupancy_s = _timed(lambda: model.occupancy(x, volume))

    betas = torch.randn(1, 100, generator=gen).to(device)
    pose = torch.zeros(1, 15)
    pose[0, 3], pose[0, 6] = 0.2, CANONICAL_JAW + 0.3  # neck nod, jaw opened further
    subject = model.subject(betas, 0.5 * torch.randn(1, 50, generator=gen).to(device), pose.to(device))
    x_d = model.deformer.deform(_surface_points(model, n_roots, gen).to(device), subject)

    def search():
        candidates = model.deformer.find_roots(x_d, subject)
        choice = model.deformer.choose_roots(candidates, subject, lambda x_n: model.occupancy(x_n, volume).logit)
        return candidates, choice

    (candidates, choice), roots_s = _timed(search)
    return {
        "volume_s": round(volume_s, 4),
        "occupancy_points": n_occupancy,
        "occupancy_s": round(occupancy_s, 4),
        "occupancy_points_per_s": round(n_occupancy / occupancy_s),
        "broyden_points": n_roots,
        "broyden_candidates": int(candidates.converged.numel()),
        "broyden_s": round(roots_s, 4),
        "broyden_steps": candidates.steps,
        "broyden_candidates_converged": round(float(candidates.converged.float().mean()), 4),
        "broyden_points_valid": round(float(choice.valid.float().mean()), 4),
        "parameters": sum(p.numel() for p in model.parameters()),
    }


def bench_model(
    presets: Sequence[str] = ("small", "paper"),
    n_occupancy: int = 100_000,
    n_roots: int = 10_000,
    bases_gain: float = 2.0,
    head_model: HeadModel | None = None,
    device: str | torch.device = "cpu",
    seed: int = 0,
) -> dict:
    """Time an occupancy query and a Broyden correspondence search per preset.

    Args:
        presets: preset names to time.
        n_occupancy: points of the canonical occupancy query.
        n_roots: deformed points of the correspondence search (×5 candidates).
        bases_gain: factor on C's weight-norm gains (1 = the untrained C as initialised).
        head_model: FLAME-layout head model (metres); None = embedded, else the tiny test head.
        device: torch device to run on.
        seed: seed of the model initialisation and the random inputs.

    Returns:
        ``{"device", "threads", "torch", "head_model", "presets": {name: {timings in s, rates,
        Broyden steps and convergence fractions, parameter count}}}``.
    """
    head = head_model if head_model is not None else _default_head_model()
    dev = torch.device(device)
    return {
        "device": str(dev),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "head_model": head.source or "unnamed",
        "bases_gain": bases_gain,
        "presets": {name: _bench_preset(name, head, n_occupancy, n_roots, bases_gain, dev, seed) for name in presets},
    }
