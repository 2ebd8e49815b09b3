"""`bench_run` runs and reports its metrics (numbers are reported by ``ganhead bench``, never asserted)."""

from __future__ import annotations

from pipeline.benchmarks.run import bench_run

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
    for stage in ("export", "validate"):  # CPU time, validate's forked checkers included
        assert report[f"stage_{stage}_cpu_s"] > 0


def test_speed_table_states_each_figure_with_its_baseline():
    from pipeline.benchmarks import machine_info, speed_markdown

    report = {
        "machine": machine_info(),
        "results": {
            "network": {
                "matmul_2048_gflops": 80.0,
                "occupancy": {
                    "flops_per_point": 128000,
                    "points_per_s": 300000,
                    "gflops": 38.4,
                    "ratio_to_matmul": 0.48,
                },
            },
            "run": {
                "avatars": 4,
                "avatars_per_min_1w": 3.0,
                "avatars_per_min_2w": 5.7,
                "speedup_2w": 1.9,
                "stage_extract_s": 2.5,
                "stage_extract_cpu_s": 2.25,
                "stage_bake_s": 1.5,
                "stage_bake_cpu_s": 1.0,
            },
            "fit": {"scan_s": 120.0, "flame_fit_s": 15.0, "ganhead_fit_s": 75.0, "wrap_s": 20.0, "steps": "150+150"},
        },
    }
    table = speed_markdown(report)
    assert f"{report['machine']['cores']} cores" in table
    assert "| 48% |" in table and "80.0 GFLOP/s" in table  # the network against the same run's matmul
    assert "| 1.9× |" in table and "1 worker: 3.0" in table
    assert "| 1.50× |" in table and "= 90.0" in table  # both fits (FLAME-layout + eq. 16) against the 60 s goal
    assert "surface query: points/s (1 thread) | n/a" in table  # a bench that did not run says so
    assert "| | extract | bake | all |" in table  # per-stage wall and CPU seconds, and their sum
    assert "| wall | 2.5 | 1.5 | 4.00 |" in table and "| CPU | 2.25 | 1.0 | 3.25 |" in table
