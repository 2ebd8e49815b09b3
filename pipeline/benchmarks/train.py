"""The ``train`` bench: seconds per stage-1 and stage-2 training step at the ``small`` preset."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import torch

from pipeline.errors import UserError
from pipeline.model.head_model import load_head_model
from pipeline.training.dataset import SamplingSpec
from pipeline.training.trainer import StepCallback, TrainConfig, train


def bench_train(steps: int = 3, batch_size: int | None = None, seed: int = 0) -> dict[str, Any]:
    """Seconds per stage-1 and stage-2 step at the ``small`` preset and the default batch, for ``ganhead bench``.

    A toy cache of 4 posed copies of the head model (embedded, else the tiny test model) is
    prepared in a temporary folder; each stage runs one warm-up step and then ``steps`` timed
    steps from a fresh model. An untrained C is nearly affine, so Broyden converges in very few
    steps here; a trained model's steps are longer (``broyden_steps`` reports what was used).

    Returns:
        ``{"preset", "head_model", "threads", "batch_stage1", "batch_stage2", "points_stage1",
        "points_stage2", "stage1_s_per_step", "stage2_s_per_step", "broyden_steps_stage1"}``.
    """
    import tempfile

    from pipeline.model.tiny_head import tiny_head_model
    from pipeline.training.toy_cache import build_toy_cache

    try:
        head = load_head_model()
    except UserError:
        head = tiny_head_model()
    sampling = SamplingSpec()
    out: dict[str, Any] = {"preset": "small", "head_model": head.source or "tiny", "threads": torch.get_num_threads()}
    with tempfile.TemporaryDirectory(prefix="ganhead-bench-train-") as tmp:
        cache = build_toy_cache(Path(tmp) / "toy", head, n_scans=4, points=5000, seed=seed)
        run = Path(tmp) / "run"
        timings: dict[int, list[float]] = {1: [], 2: []}
        broyden: list[float] = []

        def record(stage: int) -> StepCallback:
            def cb(step: int, row: dict[str, float]) -> None:
                if step > 1:
                    timings[stage].append(row["seconds"])
                    if stage == 1:
                        broyden.append(row.get("broyden_steps", 0.0))

            return cb

        for stage in (1, 2):
            config = TrainConfig(stage=stage, steps=steps + 1, seed=seed, batch_size=batch_size, checkpoint_every=10**9)
            train(cache, run, config, "small", head_model=head, progress=False, on_step=record(stage))
            out[f"batch_stage{stage}"] = config.batch
        out["points_stage1"] = sampling.near + sampling.uniform
        out["points_stage2"] = sampling.surface
        out["stage1_s_per_step"] = round(sum(timings[1]) / len(timings[1]), 3)
        out["stage2_s_per_step"] = round(sum(timings[2]) / len(timings[2]), 3)
        out["broyden_steps_stage1"] = round(sum(broyden) / max(1, len(broyden)), 2)
    return out


if __name__ == "__main__":  # pragma: no cover - manual timing
    print(json.dumps(bench_train(), indent=2), file=sys.stdout)
