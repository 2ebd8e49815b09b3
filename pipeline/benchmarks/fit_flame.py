"""The ``fit_flame`` bench: FLAME-layout fit accuracy on synthetic scans whose parameters are known."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.fit_flame import DEFAULT_ITERATIONS, face_vertex_error_mm, fit_dataset
from pipeline.model.head_model import HeadModel


def bench_fit_flame(
    scans: int = 3,
    resolution: int = 128,
    iterations: int = DEFAULT_ITERATIONS,
    workers: int | None = None,
    model: HeadModel | None = None,
) -> dict[str, Any]:
    """Fit accuracy on synthetic scans whose parameters are known.

    Generates ``scans`` synthetic scans (different identities, hair and expressions), removes
    their parameter files, fits them with `fit_dataset` and compares the fitted and true
    face-region vertices (`face_vertex_error_mm`, target < 2 mm).

    Returns:
        ``{"name", "scans", "resolution", "iterations", "face_vertex_error_mm" (mean),
        "face_vertex_error_mm_max", "per_scan", "seconds_per_scan", "target_mm"}``.
    """
    from pipeline.data.synth.dataset import SynthSettings, synth_dataset
    from pipeline.model.head_model import load_head_model

    model = model if model is not None else load_head_model()
    workers = workers if workers is not None else min(2, os.cpu_count() or 1)
    tmp = Path(tempfile.mkdtemp(prefix="ganhead-bench-fit-"))
    try:
        settings = SynthSettings(identities=scans, expressions=2, seed=777, resolution=resolution)
        synth_dataset(tmp, settings, model, workers=workers)
        truth = {}
        keep = {f"{i + 1:03d}_{(i % 2) + 1:02d}" for i in range(scans)}  # one expression per identity
        for folder in sorted(p for p in tmp.iterdir() if p.is_dir()):
            npz = folder / f"{folder.name}_flame.npz"
            if folder.name not in keep:
                shutil.rmtree(folder)
                continue
            with np.load(npz) as data:
                truth[folder.name] = {k: data[k] for k in data.files}
            npz.unlink()
        (tmp / "index.csv").unlink()  # list the remaining folders
        report = fit_dataset(tmp, model, iterations=iterations, workers=workers)
        errors = {}
        for rec in report.fitted:
            with np.load(tmp / rec.params_file) as data:
                fitted = {k: data[k] for k in data.files}
            errors[rec.id] = round(face_vertex_error_mm(model, truth[rec.id], fitted), 3)
        secs = [r.seconds for r in report.fitted]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    values = list(errors.values())
    return {
        "name": "fit_flame",
        "scans": len(values),
        "resolution": resolution,
        "iterations": iterations,
        "face_vertex_error_mm": round(float(np.mean(values)), 3) if values else None,
        "face_vertex_error_mm_max": round(float(np.max(values)), 3) if values else None,
        "per_scan": errors,
        "seconds_per_scan": round(float(np.mean(secs)), 2) if secs else None,
        "target_mm": 2.0,
    }
