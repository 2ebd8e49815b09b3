"""GANHead's two training stages: Adam, gradient clipping, auto-decoder codes, exact resume.

Reference: docs/model.md §5 (the values: docs/model.md §5.7).

- Stage 1 optimises the feature generator, G's MLP, D, C and z_shape with Adam (lr 1e-3, betas
  (0.9, 0.999)) on `pipeline.training.losses.stage1_losses`; the bone losses run during the
  first epoch (10 items per scan per epoch).
- Stage 2 starts from the stage-1 checkpoint and optimises only N, T, z_detail and z_color
  (lr 2e-3) on `stage2_losses`.
- Both clip the global gradient norm at 0.1 (the reference's ``gradient_clip_val``) and use no
  LR schedule. Codes are auto-decoded: one zero-initialised row per scan, optimised with the nets.

Batch size: the reference uses 32 (stage 1, on 4 GPUs) and 4 (stage 2); on 2 CPU cores the
default is `DEFAULT_BATCH` (measure with `pipeline.benchmarks.train.bench_train`; ``--batch-size`` overrides it).

Run folder ``RUN/stage<k>/``: ``last.safetensors`` (written every ``checkpoint_every`` steps and at
the end: model, optimiser, torch RNG state, step, config; `pipeline.training.checkpoint`),
``losses.csv`` and ``losses.png`` (`pipeline.training.curves`), ``config.json``.

Exact resume: every batch is a function of (seed, stage, step) (`pipeline.training.dataset`),
the model initialisation of the seed, and the optimiser state is restored bit for bit, so
training N/2 steps, stopping (or being killed after the last checkpoint) and resuming to N gives
the same parameters as N uninterrupted steps on the same machine and thread count.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from pipeline.atomic import atomic_write_text
from pipeline.errors import UserError
from pipeline.model.deformer import ModelFrame
from pipeline.model.ganhead import GANHead
from pipeline.model.head_model import HeadModel, load_head_model
from pipeline.model.presets import Preset, get_preset
from pipeline.training.checkpoint import (
    head_model_digest,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from pipeline.training.curves import plot_curves, read_csv, write_csv
from pipeline.training.dataset import SamplingSpec, TrainingCache, data_frame
from pipeline.training.losses import LossResult, Stage1Weights, Stage2Weights, stage1_losses, stage2_losses

STAGE_PARTS: dict[int, tuple[str, ...]] = {
    1: ("generator", "occupancy_net", "part_net", "deformer.deshape_net", "deformer.bases_net", "z_shape"),
    2: ("normal_net", "color_net", "z_detail", "z_color"),
}
DEFAULT_LR = {1: 1e-3, 2: 2e-3}
DEFAULT_BATCH = {1: 4, 2: 4}
CHECKPOINT_NAME = "last.safetensors"
CSV_NAME = "losses.csv"
PNG_NAME = "losses.png"
CONFIG_NAME = "config.json"
RESUME_KEYS_IGNORED = ("steps", "checkpoint_every")
FRAMES = ("reference", "data")


@dataclass(frozen=True)
class TrainConfig:
    """One training run of one stage.

    Attributes:
        stage: 1 (geometry and deformation) or 2 (normals and colour).
        steps: optimiser steps to reach (a resumed run continues up to this total).
        seed: model initialisation (stage 1) and every data draw.
        batch_size: scans per step; None = `DEFAULT_BATCH`.
        lr: Adam learning rate; None = `DEFAULT_LR` (1e-3 stage 1, 2e-3 stage 2).
        adam_betas: Adam's betas.
        grad_clip: max global gradient norm.
        broyden_steps: Broyden steps; None = the preset's (50 stage 1, 10 stage 2).
        exact_init_jacobian: stage 1 starts Broyden from the exact J⁻¹ (the reference's training mode).
        checkpoint_every: steps between checkpoints (one is always written at the end).
        pretrain_epochs: epochs with the bone losses (stage 1).
        frame: stage 1's model frame: ``reference`` (FLAME ×6 about the template centre, as
            GANHead) or ``data`` (scaled and centred so the cache's scans span ±0.9, for busts
            whose shoulders leave the reference frame's [−1, 1]³). Stage 2 keeps stage 1's.
        sampling: points per step.
    """

    stage: int
    steps: int
    seed: int = 42
    batch_size: int | None = None
    lr: float | None = None
    adam_betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 0.1
    broyden_steps: int | None = None
    exact_init_jacobian: bool = True
    checkpoint_every: int = 100
    pretrain_epochs: int = 1
    frame: str = "reference"
    sampling: SamplingSpec = field(default_factory=SamplingSpec)

    def __post_init__(self) -> None:
        if self.stage not in STAGE_PARTS:
            raise UserError(f"--stage {self.stage}: expected 1 or 2")
        if self.steps < 0:
            raise UserError(f"--steps {self.steps}: expected ≥ 0")
        if self.batch_size is not None and self.batch_size < 1:
            raise UserError(f"--batch-size {self.batch_size}: expected ≥ 1")
        if self.checkpoint_every < 1:
            raise UserError(f"--checkpoint-every {self.checkpoint_every}: expected ≥ 1")
        if self.frame not in FRAMES:
            raise UserError(f"--frame {self.frame}: expected one of {', '.join(FRAMES)}")

    @property
    def batch(self) -> int:
        return self.batch_size if self.batch_size is not None else DEFAULT_BATCH[self.stage]

    @property
    def learning_rate(self) -> float:
        return self.lr if self.lr is not None else DEFAULT_LR[self.stage]

    def to_json(self) -> dict[str, Any]:
        """Every field, with the defaults resolved (batch size, lr)."""
        data = dataclasses.asdict(self)
        data["batch_size"] = self.batch
        data["lr"] = self.learning_rate
        data["adam_betas"] = list(self.adam_betas)
        return data


@dataclass
class TrainResult:
    """What `train` did.

    Attributes:
        stage_dir: ``RUN/stage<k>``.
        checkpoint: the last checkpoint written.
        step: steps taken in total.
        started_at: the step this run started from (0, or the resumed checkpoint's).
        rows: every logged row of the stage (resumed rows included).
        seconds: wall time of this run.
    """

    stage_dir: Path
    checkpoint: Path
    step: int
    started_at: int
    rows: list[dict[str, float]]
    seconds: float


StepCallback = Callable[[int, dict[str, float]], None]


def trainable_names(model: GANHead, stage: int) -> list[str]:
    """Names of the parameters a stage optimises, in ``named_parameters`` order."""
    prefixes = tuple(p + "." for p in STAGE_PARTS[stage])
    return [n for n, _ in model.named_parameters() if n.startswith(prefixes)]


def set_trainable(model: GANHead, names: list[str]) -> list[torch.nn.Parameter]:
    """Freeze every parameter but ``names``; returns those, in ``named_parameters`` order."""
    wanted = set(names)
    params = []
    for name, param in model.named_parameters():
        param.requires_grad_(name in wanted)
        if name in wanted:
            params.append(param)
    return params


def _check_resume_config(path: Path, saved: dict[str, Any], config: TrainConfig) -> None:
    now = config.to_json()
    for key, value in now.items():
        if key in RESUME_KEYS_IGNORED:
            continue
        if json.dumps(saved.get(key), sort_keys=True) != json.dumps(value, sort_keys=True):
            raise UserError(
                f"{path}: --resume with {key}={value!r}, but the run was started with {key}={saved.get(key)!r}; "
                "use the same settings or a new --out"
            )


def _write_json(path: Path, data: dict[str, Any]) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def _stage1_model(preset: Preset, n_codes: int, head: HeadModel, seed: int, frame: ModelFrame) -> GANHead:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = GANHead(preset, n_codes, head, frame)
    if preset.template_prior and model.template_prior is not None:
        model.template_prior.build_()
    return model


class _Reporter:
    """A rich progress bar with the losses on a terminal; plain lines every few steps otherwise."""

    def __init__(self, enabled: bool, stage: int, start: int, total: int) -> None:
        self.enabled = enabled and total > start
        self.stage, self.start, self.total = stage, start, total
        self.every = max(1, (total - start) // 50)
        self.bar: Any = None
        self.task: Any = None
        if not self.enabled:
            return
        from rich.console import Console

        self.console = Console(stderr=True)
        if self.console.is_terminal:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn(f"stage {stage}"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[losses]}"),
                console=self.console,
            )
            self.bar.start()
            self.task = self.bar.add_task("train", total=total, completed=start, losses="")

    @staticmethod
    def _text(row: dict[str, float]) -> str:
        skip = ("step", "seconds", "lr", "lbs_points", "broyden_steps")
        return " ".join(f"{k} {v:.4g}" for k, v in row.items() if k not in skip)

    def update(self, step: int, row: dict[str, float]) -> None:
        if not self.enabled:
            return
        if self.bar is not None:
            self.bar.update(self.task, completed=step, losses=self._text(row))
        elif (step - self.start) % self.every == 0 or step == self.total:
            self.console.print(
                f"stage {self.stage} step {step}/{self.total} {self._text(row)}", markup=False, highlight=False
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def train(
    data: str | Path,
    out: str | Path,
    config: TrainConfig,
    preset: str | Preset | None = "small",
    *,
    resume: bool = False,
    init: str | Path | None = None,
    warm: str | Path | None = None,
    head_model: HeadModel | None = None,
    device: str | torch.device = "cpu",
    progress: bool = True,
    on_step: StepCallback | None = None,
) -> TrainResult:
    """Train one stage, or resume it.

    Args:
        data: the prepared cache (``ganhead data prepare``).
        out: the run folder; this stage writes ``out/stage<k>/``.
        config: the run's settings.
        preset: preset name or object for a new stage-1 run; for stage 2 and resumed runs the
            checkpoint's preset is used, and a given name must match it (None = no check).
        resume: continue from ``out/stage<k>/last.safetensors`` up to ``config.steps``.
        init: stage 2 only: the stage-1 checkpoint to start from (default ``out/stage1/last.safetensors``).
        warm: a new stage-1 run only: a checkpoint whose compatible networks it starts from, in its
            model frame (`pipeline.training.warm_start`).
        head_model: the head model (metres); None = ``$FLAME_MODEL_PATH`` or the embedded one.
        device: torch device.
        progress: show a progress bar (stderr).
        on_step: called after each step with (steps taken, logged row).

    Returns:
        `TrainResult`.

    Raises:
        UserError: bad cache, missing or mismatched checkpoint, or a run that exists without --resume.
    """
    start_time = time.perf_counter()
    out = Path(out)
    stage = config.stage
    stage_dir = out / f"stage{stage}"
    last = stage_dir / CHECKPOINT_NAME
    head = head_model if head_model is not None else load_head_model()
    digest = head_model_digest(head)
    dev = torch.device(device)

    ckpt = None
    provenance: dict[str, Any] = {}
    init_ids: list[str] = []
    if resume:
        if not last.is_file():
            raise UserError(f"{last}: no checkpoint to resume; run without --resume to start stage {stage}")
        ckpt = load_checkpoint(last)
        if ckpt.stage != stage:
            raise UserError(f"{last}: a stage-{ckpt.stage} checkpoint, expected stage {stage}")
        _check_resume_config(last, ckpt.train_config, config)
        model = model_from_checkpoint(ckpt, head)
        provenance = dict(ckpt.extra.get("provenance", {}))
    elif last.is_file():
        raise UserError(f"{last}: this stage already has a checkpoint; pass --resume to continue it or use a new --out")
    elif stage == 2:
        source = Path(init) if init is not None else out / "stage1" / CHECKPOINT_NAME
        if not source.is_file():
            raise UserError(f"{source}: stage-1 checkpoint not found; run `ganhead train --stage 1 --out {out}` first")
        first = load_checkpoint(source)
        if first.stage != 1:
            raise UserError(f"{source}: a stage-{first.stage} checkpoint; stage 2 starts from a stage-1 checkpoint")
        model = model_from_checkpoint(first, head)
        provenance = {"init": str(source), "init_step": first.step}
        init_ids = list(first.scan_ids)
        if model.preset.uv_components:
            from pipeline.training.uv_texture import init_uv_texture_model

            provenance["uv_texture"] = init_uv_texture_model(model, Path(data), init_ids)
    else:
        model = None
    if model is not None and isinstance(preset, str) and preset != model.preset.name:
        raise UserError(f"--preset {preset}: the checkpoint was trained with preset {model.preset.name!r}")

    warm_model = None
    if warm is not None and model is None:
        from pipeline.training.warm_start import load_warm_start

        warm_model, warm_ids = load_warm_start(warm, head)
    if model is not None:
        frame = model.frame
    elif warm_model is not None:
        frame = warm_model.frame
    elif config.frame == "data":
        frame = data_frame(data)
    else:
        frame = ModelFrame.for_head_model(head)
    cache = TrainingCache(data, frame, config.sampling, face_vertices=head.face_mask)
    if cache.head_model_sha256 and cache.head_model_sha256 != digest:
        raise UserError(
            f"{Path(data) / 'index.json'}: prepared with head model {cache.head_model_sha256[:12]}…, "
            f"but training uses {digest[:12]}… ({head.source or 'in memory'}); prepare again or pass the same model"
        )
    if model is None:
        spec = get_preset(preset) if isinstance(preset, str) else (preset or get_preset("small"))
        model = _stage1_model(spec, cache.n_scans, head, config.seed, frame)
        scan_ids = list(cache.ids)
        if warm_model is not None:
            from pipeline.training.warm_start import warm_start

            provenance = {"warm_start": str(warm), **warm_start(model, warm_model, list(cache.ids), warm_ids)}
    else:
        scan_ids = ckpt.scan_ids if ckpt is not None else init_ids
        if scan_ids != cache.ids:
            raise UserError(
                f"{Path(data) / 'index.json'}: its scans differ from the checkpoint's code rows "
                f"({len(cache.ids)} vs {len(scan_ids)} scans); train on the same cache"
            )
    model = model.to(dev).train()
    names = trainable_names(model, stage)
    params = set_trainable(model, names)
    optimizer = torch.optim.Adam(params, lr=config.learning_rate, betas=config.adam_betas)
    rows: list[dict[str, float]] = []
    start = 0
    if ckpt is not None:
        if ckpt.param_names != names:
            raise UserError(f"{last}: its optimiser covers other parameters than stage {stage} trains")
        optimizer.load_state_dict(ckpt.optimizer_state_dict())
        if "torch" in ckpt.rng:
            torch.set_rng_state(ckpt.rng["torch"])
        start = ckpt.step
        rows = [r for r in read_csv(stage_dir / CSV_NAME) if r["step"] <= start]
    stage_dir.mkdir(parents=True, exist_ok=True)
    _write_json(
        stage_dir / CONFIG_NAME,
        {
            "train": config.to_json(),
            "preset": model.preset.name,
            "data": str(data),
            "head_model_sha256": digest,
            "n_scans": cache.n_scans,
            "provenance": provenance,
        },
    )

    pretrain_steps = config.pretrain_epochs * cache.steps_per_epoch(config.batch)
    w1, w2 = Stage1Weights(), Stage2Weights()

    def save(step: int) -> Path:
        path = save_checkpoint(
            last,
            model,
            head_model_sha256=digest,
            stage=stage,
            step=step,
            scan_ids=scan_ids,
            optimizer=optimizer,
            param_names=names,
            rng={"torch": torch.get_rng_state()},
            train_config=config.to_json(),
            extra={"provenance": provenance, "last": rows[-1] if rows else {}},
        )
        write_csv(stage_dir / CSV_NAME, rows)
        plot_curves(stage_dir / PNG_NAME, rows, title=f"GANHead stage {stage} ({model.preset.name}), {stage_dir}")
        return path

    reporter = _Reporter(progress, stage, start, config.steps)
    checkpoint = last
    try:
        for step in range(start, config.steps):
            t0 = time.perf_counter()
            result: LossResult
            if stage == 1:
                batch = cache.stage1_batch(step, config.batch, config.seed).to(dev)
                result = stage1_losses(
                    model,
                    batch,
                    w1,
                    bootstrap=step < pretrain_steps,
                    max_steps=config.broyden_steps,
                    exact_init_jacobian=config.exact_init_jacobian,
                )
            else:
                batch2 = cache.stage2_batch(step, config.batch, config.seed).to(dev)
                result = stage2_losses(model, batch2, w2, max_steps=config.broyden_steps)
            optimizer.zero_grad(set_to_none=True)
            result.total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
            optimizer.step()
            row = {"step": step + 1, **result.row(), "grad_norm": float(grad_norm)}
            row["seconds"] = time.perf_counter() - t0
            if not math.isfinite(row["loss"]):
                raise UserError(
                    f"stage {stage} step {step + 1}: the loss is {row['loss']}; lower --lr or check the data"
                )
            rows.append(row)
            reporter.update(step + 1, row)
            if on_step is not None:
                on_step(step + 1, row)
            if (step + 1) % config.checkpoint_every == 0 or step + 1 == config.steps:
                checkpoint = save(step + 1)
    finally:
        reporter.close()
    if start >= config.steps and not last.is_file():
        checkpoint = save(start)
    return TrainResult(
        stage_dir=stage_dir,
        checkpoint=checkpoint,
        step=max(start, config.steps),
        started_at=start,
        rows=rows,
        seconds=time.perf_counter() - start_time,
    )
