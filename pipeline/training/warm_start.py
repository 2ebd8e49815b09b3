"""Stage 1 from another checkpoint's networks (``ganhead train --stage 1 --warm-start CKPT``).

A new preset that keeps the networks' shapes (``anchored`` over ``small``) can start from a
trained model instead of from scratch: every weight whose name and shape agree is copied (the
generator, G, N, D, C); T's first layer takes the old colour-code columns into the new code's
trailing columns (the texture model's leading ones start at zero). Code rows are copied by scan
id where the two datasets share scans, and the source's mean code elsewhere. The warm start's
model frame must be used for the new run, because its networks operate in that frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from pipeline.model.ganhead import GANHead

CODE_TABLES = ("z_shape.weight", "z_detail.weight", "z_color.weight")


@torch.no_grad()
def warm_start(
    model: GANHead, source: GANHead, scan_ids: list[str] | None = None, source_ids: list[str] | None = None
) -> dict[str, Any]:
    """Copy ``source``'s compatible weights into ``model`` (see the module docstring).

    With both id lists, a new scan that the source was trained on too (same id: the synthetic
    generator makes a scan from its seed, identity and expression alone) starts from the source's
    code for it; the others start from the source's mean code. A colour code fills the new table's
    trailing columns (the texture model's leading ones start at zero).

    Returns:
        ``copied`` count, ``adapted`` names (T's first layer), ``skipped`` names with reasons and
        ``codes_matched``, the scans that started from their own code.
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
    matched = _copy_codes(model, source, scan_ids, source_ids) if scan_ids is not None and source_ids else 0
    return {"copied": len(copied), "adapted": adapted, "skipped": skipped, "codes_matched": matched}


def _copy_codes(model: GANHead, source: GANHead, scan_ids: list[str], source_ids: list[str]) -> int:
    row_of = {sid: i for i, sid in enumerate(source_ids)}
    matched = 0
    for name in ("z_shape", "z_detail", "z_color"):
        new, old = getattr(model, name).weight, getattr(source, name).weight
        lead = new.shape[1] - old.shape[1]
        if lead < 0:
            continue
        mean = old.mean(dim=0)
        for i, sid in enumerate(scan_ids):
            new[i, lead:] = old[row_of[sid]] if sid in row_of else mean
        matched = sum(sid in row_of for sid in scan_ids)
    return matched


def load_warm_start(path: str | Path, head_model: Any) -> tuple[GANHead, list[str]]:
    """The model of a checkpoint to warm-start from (CPU, eval mode) and its code rows' scan ids."""
    from pipeline.model.checkpoint import load_checkpoint, model_from_checkpoint

    ckpt = load_checkpoint(path)
    return model_from_checkpoint(ckpt, head_model), list(ckpt.scan_ids)
