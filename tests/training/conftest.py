"""Shared builders for the training tests: a tiny preset, the tiny head model and a toy prepared cache."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.testing.tiny_head import tiny_head_model
from pipeline.training.toy_cache import build_toy_cache


@pytest.fixture(scope="session")
def head():
    return tiny_head_model()


@pytest.fixture(scope="session")
def toy_cache(tmp_path_factory, head) -> Path:
    return build_toy_cache(tmp_path_factory.mktemp("toy"), head, n_scans=2, points=1000)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny tensors: one torch thread is faster than two on shared cores (and deterministic either way)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
