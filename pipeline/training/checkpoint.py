"""GANHead checkpoints: safetensors in, safetensors out, never an arbitrary unpickle.

A checkpoint is one ``.safetensors`` file. Tensors, by prefix:

- ``model/<name>``: the `GANHead` state dict (networks and the three code tables; FLAME's arrays
  are not stored: they are rebuilt from the head model, identified by its sha256);
- ``optim/<index>/<key>``: the optimiser's per-parameter state (Adam: ``step``, ``exp_avg``,
  ``exp_avg_sq``), ``<index>`` into the ordered parameter names recorded in the metadata;
- ``stats/<table>/mean`` and ``stats/<table>/std``: the per-dimension code statistics that
  sampling draws from (docs/model.md §5.5);
- ``rng/torch``: the torch CPU generator state (uint8).

Everything else is JSON in the safetensors metadata under ``"ganhead"``: the format version, the
full preset (so ``dataclasses.replace`` variants rebuild exactly), ``n_codes``, the head model's
sha256, the model frame, the training stage and step, the scan ids (row i of every code table is
scan i), the optimiser's param groups and parameter names, the training configuration and free
extras (e.g. the last losses).

Loading: ``.safetensors`` is parsed by safetensors (data only). A ``.pt`` / ``.pth`` / ``.ckpt`` /
``.pkl`` file is read only with ``torch.load(weights_only=True)`` and must hold
``{"tensors": {name: Tensor}, "metadata": json_str}``; torch's restricted unpickler refuses any
other object, so a malicious pickle never runs. Any other file type is a `UserError`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from pipeline.atomic import atomic_path
from pipeline.errors import UserError

# Reading lives in pipeline.model.checkpoint (the one loader); re-exported so training code keeps working.
from pipeline.model.checkpoint import (
    EMBEDDED_CHECKPOINT,
    FORMAT,
    FORMAT_VERSION,
    SAFETENSORS_SUFFIXES,
    TRAIN_HINT,
    WEIGHTS_ONLY_SUFFIXES,
    Checkpoint,
    head_model_digest,
    load_checkpoint,
    model_from_checkpoint,
    preset_from_dict,
    preset_to_dict,
    resolve_checkpoint,
)
from pipeline.model.deformer import ModelFrame
from pipeline.model.ganhead import GANHead
from pipeline.model.presets import Preset
from pipeline.model.sampling import CodeStatistics

__all__ = [
    "EMBEDDED_CHECKPOINT",
    "FORMAT",
    "FORMAT_VERSION",
    "SAFETENSORS_SUFFIXES",
    "TRAIN_HINT",
    "WEIGHTS_ONLY_SUFFIXES",
    "Checkpoint",
    "export_checkpoint",
    "head_model_digest",
    "load_checkpoint",
    "model_from_checkpoint",
    "preset_from_dict",
    "preset_to_dict",
    "resolve_checkpoint",
    "save_checkpoint",
]

# ----------------------------------------------------------------------------------------------
# Saving


def _contiguous(t: torch.Tensor) -> torch.Tensor:
    return t.detach().to("cpu").contiguous().clone()


def save_checkpoint(
    path: str | Path,
    model: GANHead,
    *,
    head_model_sha256: str,
    stage: int = 0,
    step: int = 0,
    scan_ids: list[str] | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    param_names: list[str] | None = None,
    rng: dict[str, torch.Tensor] | None = None,
    train_config: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically (temporary name, then rename).

    Args:
        path: destination ``.safetensors`` file.
        model: the model; its state dict and code statistics are stored.
        head_model_sha256: `head_model_digest` of the head model it was built with.
        stage: training stage (1, 2; 0 = not from training).
        step: optimiser steps taken.
        scan_ids: scan id of each code row.
        optimizer: optimiser whose state is stored (its params must be ``param_names`` in order).
        param_names: names (in ``model.named_parameters()``) of the optimised parameters.
        rng: named RNG states to store (uint8 tensors).
        train_config: JSON-ready training configuration.
        extra: JSON-ready free facts.

    Returns:
        The path written.
    """
    path = Path(path)
    tensors: dict[str, torch.Tensor] = {f"model/{k}": _contiguous(v) for k, v in model.state_dict().items()}
    for name, t in CodeStatistics.from_model(model).as_tensors().items():
        tensors[f"stats/{name}"] = _contiguous(t)
    groups: list[dict[str, Any]] = []
    if optimizer is not None:
        state = optimizer.state_dict()
        for index, entries in state["state"].items():
            for key, value in entries.items():
                if not isinstance(value, torch.Tensor):
                    value = torch.tensor(value)
                tensors[f"optim/{int(index)}/{key}"] = _contiguous(value)
        for group in state["param_groups"]:
            groups.append({k: (list(v) if isinstance(v, tuple) else v) for k, v in group.items()})
    for name, t in (rng or {}).items():
        tensors[f"rng/{name}"] = _contiguous(t)
    meta = _metadata(
        model.preset,
        model.n_codes,
        model.frame,
        head_model_sha256=head_model_sha256,
        stage=stage,
        step=step,
        scan_ids=list(scan_ids or []),
        groups=groups,
        param_names=list(param_names or []),
        train_config=train_config or {},
        extra=extra or {},
    )
    return _write(path, tensors, meta)


def _metadata(
    preset: Preset,
    n_codes: int,
    frame: ModelFrame,
    *,
    head_model_sha256: str,
    stage: int,
    step: int,
    scan_ids: list[str],
    groups: list[dict[str, Any]],
    param_names: list[str],
    train_config: dict[str, Any],
    extra: dict[str, Any],
) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "preset": preset_to_dict(preset),
        "n_codes": int(n_codes),
        "stage": int(stage),
        "step": int(step),
        "frame": {"scale": frame.scale, "origin": list(frame.origin)},
        "head_model_sha256": head_model_sha256,
        "scan_ids": scan_ids,
        "optimizer_groups": groups,
        "param_names": param_names,
        "train_config": train_config,
        "extra": extra,
    }


def _write(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> Path:
    """safetensors file with the JSON facts under ``"ganhead"``, written to a temporary name and renamed."""
    from safetensors.torch import save_file

    if path.suffix not in SAFETENSORS_SUFFIXES:
        raise UserError(f"{path}: checkpoints are written as .safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT, "ganhead": json.dumps(meta, sort_keys=True)})
    return path


def export_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """Write the inference part of a checkpoint: model, code statistics and facts, no optimiser or RNG state.

    Args:
        src: a training checkpoint (``.safetensors`` or weights-only).
        dst: the ``.safetensors`` file to write (e.g. the embedded checkpoint).

    Returns:
        The path written.
    """
    ckpt = load_checkpoint(src)
    tensors = {f"model/{k}": _contiguous(v) for k, v in ckpt.model_state.items()}
    tensors.update({f"stats/{k}": _contiguous(v) for k, v in ckpt.code_stats.as_tensors().items()})
    meta = _metadata(
        ckpt.preset,
        ckpt.n_codes,
        ckpt.frame,
        head_model_sha256=ckpt.head_model_sha256,
        stage=ckpt.stage,
        step=ckpt.step,
        scan_ids=ckpt.scan_ids,
        groups=[],
        param_names=[],
        train_config=ckpt.train_config,
        extra={**ckpt.extra, "exported_from": Path(src).name},
    )
    return _write(Path(dst), tensors, meta)
