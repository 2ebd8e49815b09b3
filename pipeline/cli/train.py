"""``ganhead train --data CACHE --stage 1|2 --preset small --out RUN [--steps N] [--resume] [--seed S]``.

Register with ``app.add_typer(train.app)`` (no name: the command itself is ``train``).
Exit 0 when the stage reached ``--steps``; 2 on bad usage or input (missing cache, mismatched
checkpoint, an existing run without ``--resume``).
"""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.cli._common import console
from pipeline.errors import UserError

REFINE_DIR = "stage1_bases"  # pipeline.training.bases_refine.REFINE_DIR, without importing torch here

app = typer.Typer(add_completion=False)

DEFAULT_STEPS = {1: 2000, 2: 1000}

_HELP = """Train GANHead on a prepared cache (`ganhead data prepare`). Stage 1 learns geometry and
deformation (G, the feature generator, D, C, z_shape) from occupancy samples; stage 2 starts from
RUN/stage1/last.safetensors and learns normals and colour (N, T, z_detail, z_color) from surface
samples. Writes RUN/stage<k>/last.safetensors every --checkpoint-every steps, losses.csv and
losses.png. --resume continues a stopped or killed run exactly (same parameters as an
uninterrupted run). Deterministic for a seed."""


def set_threads(threads: int) -> None:
    """Set torch's intra-op threads (0 = leave torch's default)."""
    if threads < 0:
        raise UserError(f"--threads {threads}: expected ≥ 0")
    if threads:
        import torch

        torch.set_num_threads(threads)


@app.command("train", help=_HELP)
def train(
    data: Path = typer.Option(..., "--data", help="Prepared cache folder (index.json + <id>.npz)."),
    stage: int = typer.Option(..., "--stage", min=1, max=2, help="1: geometry and deformation; 2: normals and colour."),
    out: Path = typer.Option(..., "--out", help="Run folder; this stage writes RUN/stage<k>/."),
    preset: str = typer.Option("small", "--preset", help="Model sizes: small (2 CPU cores) or paper."),
    steps: int | None = typer.Option(
        None,
        "--steps",
        min=0,
        help=f"Total optimiser steps of the stage (default {DEFAULT_STEPS[1]} / {DEFAULT_STEPS[2]}).",
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue RUN/stage<k>/last.safetensors up to --steps."),
    seed: int = typer.Option(42, "--seed", min=0, help="Seed of the initialisation and of every data draw."),
    batch_size: int | None = typer.Option(None, "--batch-size", min=1, help="Scans per step (default 4)."),
    lr: float | None = typer.Option(None, "--lr", min=0.0, help="Adam learning rate (default 1e-3 / 2e-3)."),
    checkpoint_every: int = typer.Option(100, "--checkpoint-every", min=1, help="Steps between checkpoints."),
    broyden_steps: int | None = typer.Option(
        None, "--broyden-steps", min=1, help="Broyden steps per query (default: the preset's, 50 / 10)."
    ),
    exact_jacobian: bool = typer.Option(
        True,
        "--exact-jacobian/--lbs-jacobian",
        help="Stage 1: start Broyden from the exact inverse Jacobian (the reference) or the cheaper LBS estimate.",
    ),
    frame: str = typer.Option(
        "reference",
        "--frame",
        help="Stage 1's model frame: reference (FLAME x6 about the template, as GANHead) or data (fitted so the "
        "cache's busts span +-0.9 of the generator's [-1, 1]^3).",
    ),
    init: Path | None = typer.Option(
        None,
        "--init",
        help="Stage 2: stage-1 checkpoint (default RUN/stage1_bases/last.safetensors if --refine-bases made one, "
        "else RUN/stage1/last.safetensors).",
    ),
    warm: Path | None = typer.Option(
        None,
        "--warm-start",
        help="Stage 1: start from this checkpoint's networks (same layer shapes) in its model frame; codes start at 0.",
    ),
    refine_bases: int = typer.Option(
        0,
        "--refine-bases",
        min=0,
        help="Stage 1: after the stage's steps, fine-tune C alone for this many steps on canonical-space FLAME "
        "pseudo-GT (template, a shell around it, the bust volume) into RUN/stage1_bases/ (0 = skip).",
    ),
    flame_model: Path | None = typer.Option(
        None,
        "--flame-model",
        help="Head model (.pkl FLAME or .npz); default: $FLAME_MODEL_PATH, then the embedded one.",
    ),
    threads: int = typer.Option(0, "--threads", min=0, help="Torch CPU threads (0 = torch's default)."),
    device: str = typer.Option("cpu", "--device", help="Torch device, e.g. cpu or cuda."),
) -> None:
    from pipeline.model.head_model import load_head_model
    from pipeline.training.trainer import TrainConfig
    from pipeline.training.trainer import train as run_train

    set_threads(threads)
    if init is not None and stage != 2:
        raise UserError("--init: only stage 2 starts from another checkpoint")
    if refine_bases and stage != 1:
        raise UserError("--refine-bases: C is refined after stage 1; pass it with --stage 1")
    if init is None and stage == 2 and (out / REFINE_DIR / "last.safetensors").is_file():
        init = out / REFINE_DIR / "last.safetensors"
    config = TrainConfig(
        stage=stage,
        steps=DEFAULT_STEPS[stage] if steps is None else steps,
        seed=seed,
        batch_size=batch_size,
        lr=lr,
        broyden_steps=broyden_steps,
        exact_init_jacobian=exact_jacobian,
        checkpoint_every=checkpoint_every,
        frame=frame,
    )
    head = load_head_model(flame_model)
    if warm is not None and (stage != 1 or resume):
        raise UserError("--warm-start: only a new stage-1 run starts from another model's networks")
    if warm is not None and not warm.is_file():
        raise UserError(f"{warm}: --warm-start: checkpoint not found")
    result = run_train(data, out, config, preset, resume=resume, init=init, warm=warm, head_model=head, device=device)
    last = result.rows[-1] if result.rows else {}
    summary = ", ".join(f"{k} {v:.4g}" for k, v in last.items() if k not in ("step", "seconds"))
    console.print(
        f"stage {stage}: steps {result.started_at} → {result.step} in {result.seconds:.0f} s → {result.checkpoint}"
        + (f" ({summary})" if summary else ""),
        markup=False,
        highlight=False,
    )
    console.print(f"curves: {result.stage_dir / 'losses.png'}, {result.stage_dir / 'losses.csv'}", markup=False)
    if refine_bases:
        from pipeline.training.bases_refine import BasesRefineConfig
        from pipeline.training.bases_refine import refine_bases as run_refine

        refined = run_refine(
            result.checkpoint, out / REFINE_DIR, BasesRefineConfig(steps=refine_bases, seed=seed), head_model=head
        )
        console.print(
            f"bases refined: {refine_bases} steps in {refined.seconds:.0f} s, loss {refined.rows[0]['loss']:.4g} → "
            f"{refined.rows[-1]['loss']:.4g} → {refined.checkpoint}",
            markup=False,
            highlight=False,
        )
