"""A tiny head-mode job and a session cache the stage tests share for upstream results."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.config import Config, config_from_dict

TINY = {
    "batch": {"count": 1, "seed": 3},
    "source": {"mode": "head"},
    "lod": {"faces": [2000, 500]},
    "bake": {"texture_sizes": [128, 64]},
    "preview": {"size": 64},
    "executor": {"workers": 1},
}


@pytest.fixture(scope="session")
def tiny() -> Config:
    """One avatar, small LODs and textures."""
    return config_from_dict(TINY, "tiny")


@pytest.fixture(scope="session")
def stage_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An OUT folder whose cache the stage tests share (upstream stages run once)."""
    return tmp_path_factory.mktemp("stages") / "out"
