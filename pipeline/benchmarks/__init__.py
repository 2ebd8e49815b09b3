"""``ganhead bench``: speed and memory of each part, measured on this machine, as JSON.

Every benchmark lives in this package, one module per bench (``flame``, ``render``, ``model``,
``network``, ``synth``, ``fit_flame``, ``prepare``, ``extract``, ``run``, ``train``, ``fit``);
this module holds the suite: `BENCHES`, `run_benches`, the machine line and the README's speed
table (`speed_markdown`). Each entry of `BENCHES` names a function
``() -> dict[str, float | int | str]`` by dotted path; they are imported only when run, so a bench
of an unfinished part cannot break the others. Numbers are reported, never asserted: tests only
check that the benches run.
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
    "flame": "pipeline.benchmarks.flame:bench_flame",
    "render": "pipeline.benchmarks.render:bench_render",
    "model": "pipeline.benchmarks.model:bench_model",
    "network": "pipeline.benchmarks.network:bench_network",
    "synth": "pipeline.benchmarks.synth:bench_synth",
    "fit_flame": "pipeline.benchmarks.fit_flame:bench_fit_flame",
    "prepare": "pipeline.benchmarks.prepare:bench_prepare",
    "extract": "pipeline.benchmarks.extract:bench_extract",
    "run": "pipeline.benchmarks.run:bench_run",
    "train": "pipeline.benchmarks.train:bench_train",
    "fit": "pipeline.benchmarks.fit:bench_fit",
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
        "load_average": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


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


def _get(results: dict[str, Any], *keys: str) -> Any:
    value: Any = results
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return value


def speed_markdown(report: dict[str, Any]) -> str:
    """The README's speed table from a bench report (the ``network``, ``run`` and ``fit`` benches).

    Each figure comes with its same-run baseline: the network's share of a 2048³ matmul, 2 workers
    against 1, the fit against its goal; the machine line says what it ran on.
    """
    m = report["machine"]
    r = report["results"]
    rows = [
        "| figure | value | baseline in the same run | ratio |",
        "|---|---:|---|---:|",
    ]

    def fmt(value: Any, spec: str = "") -> str:
        return "n/a" if value is None else format(value, spec)

    matmul = _get(r, "network", "matmul_2048_gflops")
    for query in ("occupancy", "surface"):
        q = _get(r, "network", query) or {}
        rows.append(f"| network, {query} query: FLOPs per point | {fmt(q.get('flops_per_point'), ',')} | | |")
        rows.append(
            f"| network, {query} query: points/s (1 thread) | {fmt(q.get('points_per_s'), ',')} "
            f"({fmt(q.get('gflops'))} GFLOP/s) | 2048³ fp32 matmul, 1 thread: {fmt(matmul)} GFLOP/s "
            f"| {fmt(q.get('ratio_to_matmul'), '.0%')} |"
        )
    run = r.get("run") or {}
    one, two = run.get("avatars_per_min_1w"), run.get("avatars_per_min_2w")
    rows.append(
        f"| default job, {fmt(run.get('avatars'))} avatars: avatars/min, 1 worker | {fmt(one)} "
        f"({fmt(run.get('seconds_1w'))} s; {fmt(run.get('cpu_s_per_avatar_1w'))} CPU s/avatar) | | |"
    )
    rows.append(
        f"| default job: avatars/min, 2 workers | {fmt(two)} ({fmt(run.get('seconds_2w'))} s) | 1 worker: "
        f"{fmt(one)}; two plain-Python processes: {fmt(run.get('machine_speedup_2w'))}× | "
        f"{fmt(run.get('speedup_2w'))}× |"
    )
    rows.append(
        f"| default job: peak RSS per worker | {fmt(run.get('peak_rss_mib_per_worker_1w'))} MiB (1 worker), "
        f"{fmt(run.get('peak_rss_mib_per_worker_2w'))} MiB (2 workers) | goal 3 GB | |"
    )
    fit = r.get("fit") or {}
    flame_s, ganhead_s = fit.get("flame_fit_s"), fit.get("ganhead_fit_s")
    both = None if flame_s is None or ganhead_s is None else round(flame_s + ganhead_s, 2)
    rows.append(
        f"| scan fit ({fmt(fit.get('steps'))} steps, {fmt(fit.get('threads'))} thread): wall s | FLAME-layout "
        f"{fmt(flame_s)} + GANHead eq. 16 {fmt(ganhead_s)} = {fmt(both)}; then the wrap {fmt(fit.get('wrap_s'))}; "
        f"the whole scan with extraction and metrics {fmt(fit.get('scan_s'))} ({fmt(fit.get('scan_cpu_s'))} CPU s) "
        f"| goal: both fits ≤ 60 s | {'n/a' if both is None else format(both / 60.0, '.2f')}× |"
    )
    stages = [
        k[len("stage_") : -len("_s")]
        for k in run
        if k.startswith("stage_") and k.endswith("_s") and not k.endswith("_cpu_s")
    ]
    order = run.get("stage_order") or []  # the graph's run order (a JSON report's keys come sorted)
    stages.sort(key=lambda name: order.index(name) if name in order else len(order))
    head = "| | " + " | ".join(stages) + " | all |"
    sep = "|---|" + "---:|" * (len(stages) + 1)

    def total(suffix: str) -> str:
        values = [run.get(f"stage_{s}{suffix}") for s in stages]
        return "n/a" if any(v is None for v in values) else format(sum(values), ".2f")

    vals = "| wall | " + " | ".join(fmt(run.get(f"stage_{s}_s")) for s in stages) + f" | {total('_s')} |"
    cpu_vals = "| CPU | " + " | ".join(fmt(run.get(f"stage_{s}_cpu_s")) for s in stages) + f" | {total('_cpu_s')} |"
    machine = (
        f"{m.get('cores')} cores ({m.get('cpu')}), {m.get('memory_gib')} GiB, Python {m.get('python')}, "
        f"torch {m.get('torch')}; load average {m.get('load_average', 'n/a')} at the start"
    )
    parts = ["Machine: " + machine, "", *rows]
    if stages:
        parts += ["", "Per-stage means with 1 worker, seconds (wall, and CPU of the worker and its children):", ""]
        parts += [head, sep, vals, cpu_vals]
    return "\n".join(parts) + "\n"


def write_json(report: dict[str, Any], path: Path) -> Path:
    """Write the report atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_text(path, json.dumps(report, indent=2, sort_keys=True) + "\n")
