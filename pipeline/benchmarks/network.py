"""``ganhead bench --only network``: the avatar fields' speed against this machine's matmul rate.

Everything runs on one torch thread, as the stages do (`pipeline.stages._artifacts.one_torch_thread`),
in this process, back to back: first a 2048³ float32 matrix product (the machine's matmul-bound
rate, the baseline), then the embedded checkpoint's occupancy query (D + G, what MISE calls) and
surface query (D + G + N + T and the face-atlas colour, what extraction calls at the surface's
vertices) through `pipeline.build.fields.GanheadFields`, at points spread over the extraction cube.
Reported: matrix-product FLOPs per point, points per second, the achieved GFLOP/s and its ratio to
the matmul's. Numbers are reported, never asserted.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _best_cpu(fn: Callable[[], Any], repeats: int) -> float:
    """The fastest of ``repeats`` runs in CPU seconds of this process (robust to other jobs' load)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.process_time()
        fn()
        best = min(best, time.process_time() - start)
    return max(best, 1e-9)


def matmul_gflops(size: int = 2048, repeats: int = 3) -> float:
    """float32 ``size``³ matrix product on the current torch threads, GFLOP/s."""
    import torch

    gen = torch.Generator().manual_seed(0)
    a = torch.randn(size, size, generator=gen)
    b = torch.randn(size, size, generator=gen)
    a @ b  # warm-up
    return 2.0 * size**3 / _best_cpu(lambda: a @ b, repeats) / 1e9


def bench_network(points: int = 131_072, surface_points: int = 32_768, repeats: int = 2) -> dict[str, Any]:
    """The network queries' FLOPs per point, points/s and share of the matmul rate, one thread.

    Args:
        points: points of the occupancy query.
        surface_points: points of the surface query (near the template, where the colour path runs).
        repeats: timed repetitions (the fastest counts).

    Returns:
        ``matmul_2048_gflops``, and per query (``occupancy``, ``surface``): ``flops_per_point``,
        ``points_per_s``, ``gflops`` and ``ratio_to_matmul``.
    """
    import torch

    from pipeline.build.fields import GanheadFields
    from pipeline.model.checkpoint import load_checkpoint, model_from_checkpoint, resolve_checkpoint

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = model_from_checkpoint(load_checkpoint(resolve_checkpoint(None)), None)
        p = model.preset
        rng = np.random.default_rng(0)
        fields = GanheadFields(
            model,
            rng.normal(size=p.dim_shape) * 0.1,
            np.zeros(p.dim_detail),
            np.zeros(p.dim_color),
        )
        verts = fields.fields.flame_vertices
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        cube = (lo + rng.random((points, 3)) * (hi - lo)).astype(np.float32)
        near = verts[rng.integers(0, len(verts), surface_points)] + rng.normal(scale=0.02, size=(surface_points, 3))
        near = near.astype(np.float32)
        fields.occupancy(cube[:4096])  # warm-up
        fields.surface(near[:1024])
        matmul = matmul_gflops()
        out: dict[str, Any] = {
            "threads": 1,
            "chunk": fields.chunk,
            "preset": p.name,
            "matmul_2048_gflops": round(matmul, 1),
        }
        for name, query, pts in (("occupancy", fields.occupancy, cube), ("surface", fields.surface, near)):
            seconds = _best_cpu(lambda q=query, x=pts: q(x), repeats)
            flops = fields.flops_per_point(name)
            rate = len(pts) / seconds
            gflops = rate * flops / 1e9
            out[name] = {
                "points": len(pts),
                "flops_per_point": flops,
                "points_per_s": round(rate),
                "gflops": round(gflops, 1),
                "ratio_to_matmul": round(gflops / matmul, 3),
            }
        out["matmul_2048_gflops_after"] = round(matmul_gflops(), 1)  # the load may change while it runs
        return out
    finally:
        torch.set_num_threads(before)
