"""A tiny *untrained* GANHead checkpoint for tests and quick checks of the sample/fit stage graphs.

The structure of the ``small`` preset with every size shrunk (`pipeline.training.toy_cache.tiny_preset`),
freshly initialised, with code tables and the bases head drawn at random so that sampled codes
differ between avatars and the expression and pose blendshapes are not empty. The avatars it makes
are meaningless (an untrained occupancy is a blob, possibly the whole grid): this exists to test
plumbing, never looks.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch


def write_tiny_checkpoint(path: str | Path, head_model: Any = None, n_codes: int = 4, seed: int = 0) -> Path:
    """Write a tiny untrained checkpoint (safetensors) for ``head_model``.

    Args:
        path: the ``.safetensors`` file to write.
        head_model: the FLAME-layout head model it is built on; None loads the default one.
        n_codes: rows of each code table (their spread is what sampling draws from).
        seed: initialisation seed (the global RNG state is left untouched).

    Returns:
        The path written.
    """
    from pipeline.model.checkpoint import head_model_digest
    from pipeline.model.ganhead import GANHead
    from pipeline.model.head_model import load_head_model
    from pipeline.training.checkpoint import save_checkpoint
    from pipeline.training.toy_cache import tiny_preset

    head = head_model if head_model is not None else load_head_model()
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = GANHead(tiny_preset(), n_codes, head)
        with torch.no_grad():
            for table in (model.z_shape, model.z_detail, model.z_color):
                torch.nn.init.normal_(table.weight, std=0.5)
            torch.nn.init.normal_(model.bases_net.head.weight, std=0.05)
    return save_checkpoint(Path(path), model, head_model_sha256=head_model_digest(head))
