"""Tiny jobs (head, sample, fit) and a session cache the stage tests share for upstream results."""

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
# the GANHead graphs at plumbing size: an untrained tiny checkpoint, a 32³ grid, two small LODs
TINY_MODEL = {
    "batch": {"count": 1, "seed": 3},
    "extract": {"resolution": 32, "mise_start": 16},
    "lod": {"faces": [800, 200]},
    "bake": {"texture_sizes": [64, 32]},
    "fit": {"steps": 2, "appearance_steps": 2, "points": 500, "batch": 64, "flame_iterations": 10},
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


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained tiny GANHead checkpoint for the embedded head model."""
    from pipeline.testing.tiny_ganhead import write_tiny_checkpoint

    return write_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.safetensors")


@pytest.fixture(scope="session")
def tiny_scans(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A dataset folder with one low-resolution synthetic scan (``001_01``, with its FLAME parameters)."""
    from pipeline.data.synth.dataset import SynthSettings, synth_dataset
    from pipeline.model.head_model import load_head_model

    root = tmp_path_factory.mktemp("scans")
    synth_dataset(root, SynthSettings(identities=1, expressions=1, seed=5, resolution=32), load_head_model())
    return root


@pytest.fixture(scope="session")
def tiny_sample(tiny_checkpoint: Path) -> Config:
    """One sampled avatar on the tiny checkpoint at plumbing size."""
    return config_from_dict(
        {**TINY_MODEL, "model": {"checkpoint": str(tiny_checkpoint)}, "source": {"mode": "sample"}}, "tiny_sample"
    )


@pytest.fixture(scope="session")
def tiny_fit(tiny_checkpoint: Path, tiny_scans: Path) -> Config:
    """One avatar fitted to the tiny scan (which has parameters: no FLAME-layout fit) at plumbing size."""
    scan = tiny_scans / "001_01"
    data = {
        **TINY_MODEL,
        "model": {"checkpoint": str(tiny_checkpoint)},
        "source": {"mode": "fit", "scans": [str(scan)]},
    }
    return config_from_dict(data, "tiny_fit")


@pytest.fixture(scope="session")
def tiny_codes(tiny_checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Config:
    """One avatar built from a codes file (`ganhead build`) holding the tiny checkpoint's second code row."""
    from safetensors.numpy import load_file

    from pipeline.build.codes import write_codes

    rows = load_file(str(tiny_checkpoint))

    class Codes:
        z_shape, z_detail, z_color = (rows[f"model/{name}.weight"][1] for name in ("z_shape", "z_detail", "z_color"))

    folder = tmp_path_factory.mktemp("codes")
    write_codes(folder / "a1" / "a1_codes.safetensors", Codes(), {"seed": 3})
    data = {
        **TINY_MODEL,
        "model": {"checkpoint": str(tiny_checkpoint)},
        "source": {"mode": "codes", "codes": [str(folder)]},
    }
    return config_from_dict(data, "tiny_codes")
