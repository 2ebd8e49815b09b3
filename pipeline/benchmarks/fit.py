"""``ganhead bench --only fit``: the wall time of fitting one scan, with the quality it reached.

One held-out synthetic scan (identity seed 1000, neutral expression, as the README's fit table
uses) is made in a temporary folder and fitted exactly as ``ganhead eval fit --points 30000``
does: (a) the FLAME-layout fit, (b) GANHead's eq. 16 fit from the embedded checkpoint, on one
torch thread, as the fit stage of ``ganhead run`` runs it (on 2 shared cores a second thread made
the same fit slower: 263 s instead of about 200 s wall; `ganhead eval fit --threads 1` does the
same). Reported: wall and CPU seconds of each fit and in all, Chamfer ×10² and F-scores of both
(full avatar and face), and the same-run 2048³ matmul rate as the machine's baseline. Numbers
are reported, never asserted.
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

    from pipeline.benchmarks.network import matmul_gflops
    from pipeline.data.synth.dataset import SynthSettings, synth_dataset
    from pipeline.eval.fit_eval import FitEvalSettings, evaluate_fits
    from pipeline.model.checkpoint import load_trained, resolve_checkpoint
    from pipeline.model.head_model import load_head_model
    from pipeline.stages._artifacts import one_torch_thread

    head = load_head_model()
    trained = load_trained(resolve_checkpoint(None), head)
    with tempfile.TemporaryDirectory(prefix="ganhead-bench-fit-") as tmp:
        scans = Path(tmp) / "scans"
        t0 = time.perf_counter()
        synth_dataset(scans, SynthSettings(identities=1, expressions=1, seed=identity_seed), head)
        synth_s = time.perf_counter() - t0
        settings = FitEvalSettings(points=points)
        t0, cpu0 = time.perf_counter(), time.process_time()
        with one_torch_thread():
            report = evaluate_fits(scans, Path(tmp) / "report", head, trained, settings)
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    record = report.document["scans"][0]
    fits = record.get("fits", {})

    def seconds(key: str, part: str = "fit") -> float | None:
        value = (fits.get(key) or {}).get("seconds")
        if isinstance(value, dict):  # the GANHead rows: the eq. 16 fit, the wrap, everything
            value = value.get(part)
        return round(float(value), 2) if isinstance(value, int | float) else None

    return {
        "scan": record["id"],
        "threads": 1,
        "synth_s": round(synth_s, 2),
        "flame_fit_s": seconds("flame"),
        "ganhead_fit_s": seconds("ganhead"),
        "wrap_s": seconds("ganhead", "wrap"),
        "scan_s": round(wall, 2),
        "scan_cpu_s": round(cpu, 2),
        "steps": f"{settings.fit.steps_geometry}+{settings.fit.steps_appearance}",
        "full": record["full"],
        "face": record["face"],
        "matmul_2048_gflops": round(matmul_gflops(), 1),
    }
