"""``ganhead bench`` writes a JSON report with the machine and each bench's numbers."""

from __future__ import annotations

import json

from pipeline.benchmarks import BENCHES
from pipeline.cli import main


def test_bench_writes_machine_and_numbers(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--only", "flame", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["machine"]["cores"] >= 1 and report["machine"]["torch"]
    flame = report["results"]["flame"]
    assert "error" not in flame, flame
    assert flame["forward_ms"] > 0 and flame["vertices"] > 1000
    assert "flame" in capsys.readouterr().err  # the table


def test_every_bench_entry_names_an_importable_function():
    import importlib

    for name, target in BENCHES.items():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func)), name


def test_unknown_bench_is_a_usage_error(tmp_path, capsys):
    assert main(["bench", "--only", "nope", "--out", str(tmp_path / "b.json")]) == 2
    assert "unknown bench nope" in capsys.readouterr().err
