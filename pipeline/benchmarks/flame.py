"""The ``flame`` bench: the FLAME layer's forward and backward pass on the embedded head model."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def _best_of(fn: Callable[[], Any], repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def bench_flame(batch: int = 64) -> dict[str, Any]:
    """FLAME layer forward (and backward) on the embedded head model, CPU."""
    import torch

    from pipeline.model.flame import FlameLayer
    from pipeline.model.head_model import load_head_model

    model = load_head_model()
    layer = FlameLayer(model)
    gen = torch.Generator().manual_seed(0)
    betas = torch.randn(batch, 100, generator=gen)
    expression = torch.randn(batch, 50, generator=gen)
    pose = torch.randn(batch, 15, generator=gen) * 0.2
    with torch.no_grad():
        forward = _best_of(lambda: layer(betas, expression, pose))
    betas.requires_grad_(True)
    backward = _best_of(lambda: layer(betas, expression, pose).vertices.sum().backward())
    return {
        "vertices": model.n_vertices,
        "batch": batch,
        "forward_ms": round(forward * 1e3, 2),
        "forward_heads_per_s": round(batch / forward, 1),
        "forward_backward_ms": round(backward * 1e3, 2),
    }
