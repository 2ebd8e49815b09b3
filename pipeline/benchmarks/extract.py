"""The ``extract`` bench: MISE against a dense grid on an analytic head-like occupancy (no checkpoint)."""

from __future__ import annotations

from typing import Any


def _chamfer(a: Any, b: Any) -> float:
    """Symmetric mean nearest-neighbour distance between two point sets."""
    from scipy.spatial import cKDTree

    da, _ = cKDTree(b).query(a, workers=-1)
    db, _ = cKDTree(a).query(b, workers=-1)
    return float(0.5 * (da.mean() + db.mean()))


def bench_extract(
    resolution: int = 256,
    dense: bool = True,
    start: int = 32,
    samples: int = 400_000,
    lattice: int = 129,
) -> dict[str, Any]:
    """MISE's savings and speed at the defaults, on this machine, on an analytic head-like occupancy.

    The occupancy is the embedded head model's template in the canonical pose as a signed
    distance (×50 per model unit, sign by fast winding number) sampled on a ``lattice``³ grid and
    interpolated (`pipeline.build.fields.template_fields`), so the numbers do not depend on a
    checkpoint. Measured: MISE against a dense grid at ``resolution``: evaluations, ratio,
    Chamfer distance between the two surfaces as a fraction of the head size (largest extent).
    The whole job's stage times are the ``run`` bench's.

    Args:
        resolution: final grid resolution.
        dense: also evaluate the dense grid (ratio and Chamfer).
        start: coarsest MISE resolution.
        samples: surface samples of the analytic signed distance.
        lattice: lattice of the analytic field (0 = exact evaluation, much slower).

    Returns:
        flat metrics (seconds, counts, ratios).
    """
    import time

    import numpy as np
    import torch

    from pipeline.build.fields import template_fields
    from pipeline.geometry.extract import dense_occupancy, grid_around, mise_occupancy, surface_from_grid
    from pipeline.model.head_model import load_head_model

    head = load_head_model()
    t0 = time.perf_counter()
    fields = template_fields(head, samples=samples, lattice=lattice or None)
    out: dict[str, Any] = {
        "resolution": resolution,
        "torch_threads": torch.get_num_threads(),
        "analytic_setup_seconds": round(time.perf_counter() - t0, 2),
    }
    grid = grid_around(fields.flame_vertices, resolution, 1.1)
    t0 = time.perf_counter()
    mise = mise_occupancy(fields.occupancy, grid, start)
    out["mise_seconds"] = round(time.perf_counter() - t0, 2)
    out["mise_evaluations"] = mise.n_evaluations
    out["dense_evaluations"] = grid.n_points
    out["mise_ratio"] = round(mise.n_evaluations / grid.n_points, 4)
    t0 = time.perf_counter()
    surf_m = surface_from_grid(mise, anchors=fields.anchors)
    mc_seconds = time.perf_counter() - t0
    out["marching_cubes_seconds"] = round(mc_seconds, 2)
    out["surface_faces"] = int(surf_m.faces.shape[0])
    out["watertight"] = surf_m.watertight
    if dense:
        t0 = time.perf_counter()
        full = dense_occupancy(fields.occupancy, grid)
        out["dense_seconds"] = round(time.perf_counter() - t0, 2)
        surf_d = surface_from_grid(full, anchors=fields.anchors)
        size = float(np.max(np.ptp(surf_d.points, axis=0)))
        chamfer = _chamfer(surf_m.points, surf_d.points)
        out["chamfer_model_units"] = round(chamfer, 7)
        out["chamfer_fraction_of_head"] = round(chamfer / size, 7)
        out["identical_to_dense"] = bool(
            np.array_equal(surf_m.points, surf_d.points) and np.array_equal(surf_m.faces, surf_d.faces)
        )
    return out
