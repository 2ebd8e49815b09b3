"""`bench_run` runs and reports its metrics (numbers are reported by ``ganhead bench``, never asserted)."""

from __future__ import annotations

from pipeline.runner import bench_run

from .conftest import TINY


def test_bench_run_reports_throughput_and_stage_times():
    overrides = {k: TINY[k] for k in ("lod", "bake", "preview", "source")}  # head mode: fast
    report = bench_run(count=1, workers=(1,), overrides=overrides)
    assert report["mode"] == "head" and report["avatars"] == 1
    assert report["lod_faces"] == [2000, 500] and report["texture_size"] == 128
    assert report["avatars_per_min_1w"] > 0 and report["seconds_1w"] > 0
    assert report["peak_rss_mib_per_worker_1w"] > 50  # python, numpy, pxr and the job itself
    for stage in ("head", "export", "validate", "preview"):
        assert report[f"stage_{stage}_s"] > 0
