"""``ganhead bench``: speed and memory of each part, measured on this machine, as JSON.

Each entry of `BENCHES` names a function ``() -> dict[str, float | int | str]`` by dotted path;
they are imported only when run, so a bench of an unfinished part cannot break the others.
Numbers are reported, never asserted: tests only check that the benches run.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import resource
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_write_text

BENCHES: dict[str, str] = {
    "flame": "pipeline.bench:bench_flame",
    "render": "pipeline.render.bench:bench_render",
    "model": "pipeline.model.bench_model:bench_model",
    "network": "pipeline.build.bench_fields:bench_network",
    "synth": "pipeline.data.synth:bench_synth",
    "fit_flame": "pipeline.data.fit_flame:bench_fit_flame",
    "prepare": "pipeline.data.prepare:bench_prepare",
    "extract": "pipeline.stages.extract:bench_extract",
    "run": "pipeline.runner.bench:bench_run",
    "train": "pipeline.training.trainer:bench_train",
}


def machine_info() -> dict[str, Any]:
    """What the numbers were measured on."""
    import numpy
    import torch

    mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "memory_gib": round(mem_gib, 1),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "platform": platform.platform(),
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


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


def run_benches(names: list[str] | None = None, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the named benches (all by default) and return ``{"machine": ..., "results": ...}``.

    A bench that fails is reported with its error instead of numbers; the others still run.
    """
    from pipeline.errors import UserError

    chosen = names or list(BENCHES)
    unknown = [n for n in chosen if n not in BENCHES]
    if unknown:
        raise UserError(f"--only: unknown bench {', '.join(unknown)} (known: {', '.join(BENCHES)})")
    results: dict[str, Any] = {}
    for name in chosen:
        if progress:
            progress(name)
        module_name, func_name = BENCHES[name].split(":")
        start = time.perf_counter()
        try:
            fn = getattr(importlib.import_module(module_name), func_name)
            results[name] = fn()
        except Exception as err:  # noqa: BLE001 - one failing bench must not hide the others
            results[name] = {"error": f"{type(err).__name__}: {err}"}
        results[name]["wall_s"] = round(time.perf_counter() - start, 2)
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"machine": machine_info(), "peak_rss_mib": round(peak_mib, 1), "results": results}


def write_json(report: dict[str, Any], path: Path) -> Path:
    """Write the report atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, json.dumps(report, indent=2, sort_keys=True) + "\n")
