"""A finished tiny run (3 head-mode avatars) shared by the crowd, table, review-page and engine tests."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pipeline.config import config_from_dict
from pipeline.runner.batch import run_batch

REPO = Path(__file__).resolve().parents[2]
# 3 avatars: a 2-column grid of 2 rows, so the crowd selects lod0 in front and lod1 behind
TINY = {
    "batch": {"count": 3, "seed": 7},
    "source": {"mode": "head"},
    "lod": {"faces": [2000, 500]},
    "bake": {"texture_sizes": [128, 64]},
    "preview": {"size": 64},
    "executor": {"workers": 1},
}


@pytest.fixture(scope="session")
def delivered_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``OUT`` of the finished tiny run (read-only: copy it to change it)."""
    out = tmp_path_factory.mktemp("delivery") / "out"
    result = run_batch(config_from_dict(TINY, "tiny"), out)
    assert not result.failed
    return out


def manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text(encoding="utf-8"))


def artifact_dir(name: str, tmp_path: Path) -> Path:
    """Where a test writes a file for people to look at: ``$GANHEAD_TEST_ARTIFACTS``, else
    ``<repo>/test-artifacts`` under CI, else the test's own temporary folder."""
    configured = os.environ.get("GANHEAD_TEST_ARTIFACTS")
    if configured:
        folder = Path(configured)
    elif os.environ.get("CI") == "true":
        folder = REPO / "test-artifacts"
    else:
        folder = tmp_path
    folder.mkdir(parents=True, exist_ok=True)
    return folder / name
