"""Stage 1 from another checkpoint's networks (``ganhead train --stage 1 --warm-start CKPT``).

A new preset that keeps the networks' shapes (``anchored`` over ``small``) can start from a
trained model instead of from scratch: every weight whose name and shape agree is copied
(the generator, G, N, D, C); T's first layer takes the old colour-code columns into the new
code's trailing columns (the texture model's leading ones start at zero); code tables are per
scan and are never copied (the new scans start at zero codes, i.e. at the old model's mean
avatar, as auto-decoding does). The warm start's model frame must be used for the new run,
because its networks operate in that frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from pipeline.model.ganhead import GANHead

CODE_TABLES = ("z_shape.weight", "z_detail.weight", "z_color.weight")


@torch.no_grad()
def warm_start(model: GANHead, source: GANHead) -> dict[str, Any]:
    """Copy ``source``'s compatible weights into ``model`` (see the module docstring).

    Returns:
        ``copied`` names, ``adapted`` names (T's first layer) and ``skipped`` names with reasons.
    """
    target = model.state_dict()
    copied, adapted, skipped = [], [], []
    old_color, new_color = source.preset.dim_color, model.preset.dim_color
    first_color = ("color_net.mlp.layers.0.v",)
    pe = model.preset.color.pe_dim
    for name, value in source.state_dict().items():
        if name in CODE_TABLES:
            skipped.append(f"{name}: per-scan codes")
            continue
        if name not in target:
            skipped.append(f"{name}: not in the new model")
            continue
        if target[name].shape == value.shape:
            target[name].copy_(value)
            copied.append(name)
        elif (
            name in first_color
            and new_color > old_color
            and value.shape[1] + new_color - old_color == target[name].shape[1]
        ):
            lead = new_color - old_color
            out = torch.zeros_like(target[name])
            out[:, :pe] = value[:, :pe]
            out[:, pe + lead :] = value[:, pe:]
            target[name].copy_(out)
            adapted.append(name)
        else:
            skipped.append(f"{name}: shape {tuple(value.shape)} vs {tuple(target[name].shape)}")
    model.load_state_dict(target)
    return {"copied": len(copied), "adapted": adapted, "skipped": skipped}


def load_warm_start(path: str | Path, head_model: Any) -> GANHead:
    """The model of a checkpoint to warm-start from (CPU, eval mode)."""
    from pipeline.model.checkpoint import load_checkpoint, model_from_checkpoint

    return model_from_checkpoint(load_checkpoint(path), head_model)
