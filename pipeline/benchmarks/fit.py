"""``ganhead bench --only fit``: the wall time of fitting one scan, with the quality it reached.

One held-out synthetic scan (identity seed 1000, neutral expression, as the README's fit table
uses) is made in a temporary folder and fitted exactly as ``ganhead eval fit --points 30000``
does: (a) the FLAME-layout fit, (b) GANHead's eq. 16 fit from the embedded checkpoint, on the
torch threads this process has. Reported: seconds of each fit and in all, Chamfer ×10² and
F-scores of both (full avatar and face), and the same-run 2048³ matmul rate as the machine's
baseline. Numbers are reported, never asserted.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any


def bench_fit(identity_seed: int = 1000, points: int = 30_000) -> dict[str, Any]:
    """Fit one synthetic scan with the embedded checkpoint and time it.

    Args:
        identity_seed: the dataset seed of the synthetic scan (1000: the README's held-out scans).
        points: metric samples per surface.

    Returns:
        ``flame_fit_s``, ``ganhead_fit_s``, ``scan_s`` (everything for the scan, metrics included),
        ``full`` / ``face`` metrics per method, ``matmul_2048_gflops`` and the settings.
    """
    import torch

    from pipeline.benchmarks.network import matmul_gflops
    from pipeline.data.synth.dataset import SynthSettings, synth_dataset
    from pipeline.eval.fit_eval import FitEvalSettings, evaluate_fits
    from pipeline.model.checkpoint import load_trained, resolve_checkpoint
    from pipeline.model.head_model import load_head_model

    head = load_head_model()
    trained = load_trained(resolve_checkpoint(None), head)
    with tempfile.TemporaryDirectory(prefix="ganhead-bench-fit-") as tmp:
        scans = Path(tmp) / "scans"
        t0 = time.perf_counter()
        synth_dataset(scans, SynthSettings(identities=1, expressions=1, seed=identity_seed), head)
        synth_s = time.perf_counter() - t0
        settings = FitEvalSettings(points=points)
        t0 = time.perf_counter()
        report = evaluate_fits(scans, Path(tmp) / "report", head, trained, settings)
        wall = time.perf_counter() - t0
    record = report.document["scans"][0]
    fits = record.get("fits", {})

    def seconds(key: str) -> float | None:
        info = fits.get(key) or {}
        value = info.get("seconds")
        return round(float(value), 2) if isinstance(value, int | float) else None

    return {
        "scan": record["id"],
        "threads": torch.get_num_threads(),
        "synth_s": round(synth_s, 2),
        "flame_fit_s": seconds("flame"),
        "ganhead_fit_s": seconds("ganhead"),
        "scan_s": round(wall, 2),
        "steps": f"{settings.fit.steps_geometry}+{settings.fit.steps_appearance}",
        "full": record["full"],
        "face": record["face"],
        "matmul_2048_gflops": round(matmul_gflops(), 1),
    }
