"""`bench_run`: batch throughput (avatars/minute) with 1 and 2 workers, and per-stage times.

Each measurement is a cold run (empty output folder) of the same small batch, so it includes
worker start-up, exactly as a user's first ``ganhead run`` does. Reported, never asserted.
``machine_speedup_2w`` calibrates the numbers: the speed-up two processes of a pure-Python loop
get on this machine at the time (on shared cores it is well below 2, and so is any pipeline's).
"""

from __future__ import annotations

import resource
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from pipeline.config import Config, config_from_dict


def _cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished children (pool workers)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _peak_rss_mib(workers: int) -> float:
    """Peak resident size of one worker, MiB: this process for one worker (it runs the avatars
    itself), else the largest finished child (the pool's workers; the pool is shut down by then)."""
    who = resource.RUSAGE_SELF if workers == 1 else resource.RUSAGE_CHILDREN
    return round(resource.getrusage(who).ru_maxrss / 1024, 1)


def _spin(n: int = 4_000_000) -> int:
    total = 0
    for i in range(n):
        total += i & 7
    return total


def machine_speedup(processes: int = 2) -> float:
    """Throughput of ``processes`` processes spinning a pure-Python loop relative to one."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    start = time.perf_counter()
    for _ in range(processes):
        _spin()
    serial = time.perf_counter() - start
    with ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(abs, range(processes)))  # start the workers before timing
        start = time.perf_counter()
        list(pool.map(_spin, [4_000_000] * processes))
        parallel = time.perf_counter() - start
    return serial / parallel


def bench_config(count: int, overrides: dict[str, Any] | None = None) -> Config:
    """The benchmarked job: the default settings (``sample`` mode on the embedded checkpoint), ``count`` avatars."""
    data: dict[str, Any] = {"batch": {"count": count}}
    for key, value in (overrides or {}).items():
        data[key] = {**data.get(key, {}), **value}
    return config_from_dict(data, "bench")


def bench_run(
    count: int = 4, workers: tuple[int, ...] = (1, 2), overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Avatars per minute for each worker count, the speed-up, and mean seconds per stage.

    Args:
        count: avatars per measured batch.
        workers: the worker counts to measure (local process pool; 1 runs in this process).
        overrides: config sections to override (e.g. ``{"bake": {"texture_sizes": [...]}}``).

    Returns:
        ``avatars``, ``avatars_per_min_<k>w`` and ``seconds_<k>w`` per worker count,
        ``cpu_s_per_avatar_<k>w`` (CPU time, workers included), ``peak_rss_mib_per_worker_<k>w``
        (the largest worker's peak resident size; the counts run largest first, so the in-process
        run of 1 worker comes last and the pool's figure is its workers'), ``speedup_<k>w``
        relative to the smallest count and ``machine_speedup_<k>w`` (what ``k`` processes of plain
        Python get here now), ``stage_<name>_s`` and ``stage_<name>_cpu_s`` (mean wall and CPU
        seconds over the avatars of the smallest count's run; CPU time is what a shared machine
        does not inflate) and the settings measured (``lod_faces``, ``texture_size``, ``preview``).
    """
    from pipeline.runner.batch import run_batch
    from pipeline.runner.executors import LocalExecutor

    config = bench_config(count, overrides)
    report: dict[str, Any] = {
        "avatars": count,
        "mode": config.source.mode,
        "lod_faces": list(config.lod.faces),
        "texture_size": config.bake.texture_sizes[0],
        "preview": config.preview.size,
    }
    rates: dict[int, float] = {}
    # the pools first: a spawned worker's peak counts the parent's size when it was forked, so the
    # parent must not have run avatars itself yet; one worker (in this process) comes last
    for k in sorted(workers, reverse=True):
        with tempfile.TemporaryDirectory(prefix="ganhead-bench-") as tmp:
            cpu0 = _cpu_seconds()
            start = time.perf_counter()
            result = run_batch(config, Path(tmp) / "out", executor=LocalExecutor(k), source="bench")
            seconds = time.perf_counter() - start
            cpu = _cpu_seconds() - cpu0
        report[f"cpu_s_per_avatar_{k}w"] = round(cpu / count, 2)
        report[f"peak_rss_mib_per_worker_{k}w"] = _peak_rss_mib(k)
        if result.failed:
            raise RuntimeError(f"bench_run: avatars failed: {result.failed}")
        rates[k] = 60.0 * count / seconds
        report[f"seconds_{k}w"] = round(seconds, 2)
        report[f"avatars_per_min_{k}w"] = round(rates[k], 2)
        if k == min(workers):
            for name in result.graph.names:
                times = [a["stages"][name]["seconds"] for a in result.avatars if a["stages"][name]["ran"]]
                report[f"stage_{name}_s"] = round(statistics.fmean(times), 3) if times else None
                cpu_times = [a["stages"][name].get("cpu_seconds") for a in result.avatars if a["stages"][name]["ran"]]
                cpu_times = [c for c in cpu_times if c is not None]
                report[f"stage_{name}_cpu_s"] = round(statistics.fmean(cpu_times), 3) if cpu_times else None
    base = min(workers)
    for k in workers:
        if k != base:
            report[f"speedup_{k}w"] = round(rates[k] / rates[base], 2)
            report[f"machine_speedup_{k}w"] = round(machine_speedup(k), 2)
    return report
