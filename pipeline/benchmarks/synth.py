"""The ``synth`` bench: synthetic-scan throughput (scans per minute) at the CLI's default resolution."""

from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np

from pipeline.data.synth.dataset import SynthSettings, synth_dataset
from pipeline.data.synth.scan import DEFAULT_RESOLUTION
from pipeline.model.head_model import HeadModel

BENCH_SCANS = 4  # scans of the bench (one expression per identity)


def bench_synth(
    scans: int = BENCH_SCANS,
    resolution: int = DEFAULT_RESOLUTION,
    workers: int | None = None,
    model: HeadModel | None = None,
) -> dict[str, Any]:
    """Synthetic-scan throughput at a resolution (default: the CLI's default).

    Generates ``scans`` scans (one expression per identity) into a temporary folder with
    ``workers`` processes (default: min(2, cores), the 2-core target machine) and reports
    scans per minute (target ≥ 10 on 2 cores at the default resolution).

    Returns:
        ``{"name", "scans", "resolution", "workers", "seconds", "scans_per_minute",
        "seconds_per_scan", "mean_faces", "watertight", "target_scans_per_minute"}``.
    """
    from pipeline.model.head_model import load_head_model

    model = model if model is not None else load_head_model()
    workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    settings = SynthSettings(identities=scans, expressions=1, seed=12345, resolution=resolution)
    with tempfile.TemporaryDirectory(prefix="ganhead-bench-synth-") as tmp:
        report = synth_dataset(tmp, settings, model, workers=workers)
    ok = [r for r in report.records if not r.error]
    return {
        "name": "synth",
        "scans": len(report.records),
        "resolution": resolution,
        "workers": workers,
        "seconds": round(report.seconds, 3),
        "scans_per_minute": round(60.0 * len(ok) / max(report.seconds, 1e-9), 2),
        "seconds_per_scan": round(float(np.mean([r.seconds for r in report.records])), 3),
        "mean_faces": int(np.mean([r.faces for r in ok])) if ok else 0,
        "watertight": all(r.watertight for r in ok) and len(ok) == len(report.records),
        "target_scans_per_minute": 10.0,
    }
