"""``ganhead review OUT``: the run's folder served on 127.0.0.1 until Ctrl-C (what the 3D view needs)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from .conftest import REPO, manifest


def ganhead(*args: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-m", "pipeline", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def test_review_serves_the_page_and_the_glbs_until_ctrl_c(delivered_run: Path):
    proc = ganhead("review", str(delivered_run), "--port", "0")
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"serving {delivered_run} at http://127.0.0.1:")
        assert line.rstrip().endswith("(Ctrl-C stops)")
        url = line.split(" at ", 1)[1].split()[0]
        with urllib.request.urlopen(url, timeout=10) as resp:
            assert resp.read() == (delivered_run / "index.html").read_bytes()
        glb = manifest(delivered_run)["avatars"][0]["files"]["glb"]
        base = url.rsplit("/", 1)[0]
        with urllib.request.urlopen(f"{base}/{glb}", timeout=10) as resp:
            assert resp.read() == (delivered_run / glb).read_bytes()
        with pytest.raises(urllib.error.HTTPError) as err:  # no folder listings
            urllib.request.urlopen(f"{base}/review/", timeout=10)
        assert err.value.code == 404
    finally:
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(timeout=60)  # generous: a loaded CI machine
    assert rc == 0


def test_review_of_a_folder_without_a_page_is_one_line_exit_2(tmp_path: Path):
    proc = ganhead("review", str(tmp_path), "--port", "0")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert err.strip().count("\n") == 0 and "no index.html" in err and str(tmp_path) in err
