"""A run killed with SIGKILL mid-batch, then started again: nothing finished is redone, nothing partial remains."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from pipeline.runner.cache import file_sha256

from .conftest import write_config

REPO = Path(__file__).resolve().parents[2]
SCRIPT = """
import sys
from pipeline import cli
from tests.runner.conftest import register_commands
register_commands(cli)
if __name__ == "__main__":
    sys.exit(cli.main(sys.argv[1:]))
"""
TEMP_NAME = re.compile(r"^\\..+\\.(partial|tmp)$")


def _manifest(out: Path) -> dict | None:
    try:
        return json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return None


def _children(pid: int) -> list[int]:
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        found += [int(c) for c in task.read_text().split()]
    return found


def _run_and_kill(tmp_path: Path, config: Path, out: Path, workers: int) -> tuple[set[str], list[int]]:
    """Start ``ganhead run`` in a subprocess, SIGKILL it once one avatar is finished.

    Returns:
        the cache entries (``stage/key``) that existed at the kill, and the run's child pids.
    """
    script = tmp_path / "ganhead_cli.py"
    script.write_text(SCRIPT, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, str(script), "run", str(config), "--out", str(out), "--workers", str(workers)]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            children = sorted(set(children) | set(_children(proc.pid)))
            m = _manifest(out)
            if m and any(a["status"] == "ok" for a in m["avatars"]):
                break
            assert proc.poll() is None, "the run ended before it could be killed"
            time.sleep(0.02)
        else:
            raise AssertionError("no avatar finished within 120 s")
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    m = _manifest(out)
    assert m is not None and not m["complete"]  # killed mid-batch
    entries = {f"{p.parent.name}/{p.name}" for p in (out / ".cache").glob("*/*") if (p / "entry.json").is_file()}
    return entries, children


def _assert_clean_and_complete(out: Path, before: set[str]) -> dict:
    m = _manifest(out)
    assert m["complete"] and m["summary"]["failed"] == 0
    for a in m["avatars"]:
        for name, info in a["stages"].items():
            if f"{name}/{info['key']}" in before:  # finished before the kill: taken, not redone
                assert info["cached"] and not info["ran"], (a["id"], name)
        for rel, digest in a["hashes"].items():
            assert file_sha256(out / rel) == digest
    leftovers = [p for p in out.rglob("*") if p.is_file() and TEMP_NAME.match(p.name)]
    assert leftovers == []
    assert not (out / ".cache" / "tmp").exists() or not any((out / ".cache" / "tmp").iterdir())
    return m


def test_sigkill_then_restart_redoes_nothing_finished(tmp_path: Path, cli_main):
    config = write_config(tmp_path / "tiny.yaml", batch={"count": 3})
    out = tmp_path / "out"
    before, _ = _run_and_kill(tmp_path, config, out, workers=1)
    first = _manifest(out)["avatars"][0]
    assert first["status"] == "ok" and {f"{n}/{s['key']}" for n, s in first["stages"].items()} <= before
    assert cli_main(["run", str(config), "--out", str(out), "--workers", "1"]) == 0
    m = _assert_clean_and_complete(out, before)
    assert not any(s["ran"] for s in m["avatars"][0]["stages"].values())  # the finished avatar is not redone
    assert any(s["ran"] for a in m["avatars"][1:] for s in a["stages"].values())


def test_sigkill_of_a_pool_run_takes_its_workers_and_resumes(tmp_path: Path, cli_main):
    config = write_config(tmp_path / "tiny.yaml", batch={"count": 3})
    out = tmp_path / "out"
    before, children = _run_and_kill(tmp_path, config, out, workers=2)
    assert children, "the pool run started no worker processes"
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid) for pid in children):
        assert time.monotonic() < deadline, "pool workers outlived the killed run"
        time.sleep(0.05)
    assert cli_main(["run", str(config), "--out", str(out), "--workers", "2"]) == 0
    _assert_clean_and_complete(out, before)


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split("\n")[0].lower()
    except (OSError, IndexError):
        return "zombie"
