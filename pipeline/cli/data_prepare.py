"""``ganhead data prepare DIR --out CACHE``: occupancy, surface and LBS pseudo-GT samples per scan."""

from __future__ import annotations

import os
from pathlib import Path

import typer

from pipeline.cli._common import console
from pipeline.errors import UserError, WorkFailed

FLAME_MODEL_HELP = "Head model (.pkl FLAME or .npz); default: $FLAME_MODEL_PATH, then the embedded model."


def prepare(
    dataset: Path = typer.Argument(
        ..., help="Dataset folder: DIR/index.csv + DIR/<id>/<id>.obj|ply|glb, or FaceVerse's layout."
    ),
    out: Path = typer.Option(..., "--out", help="Cache folder: CACHE/<id>.npz, index.json, report.json."),
    points: int = typer.Option(
        100_000, "--points", min=1, help="N per set: N near-surface + N uniform occupancy points and N surface points."
    ),
    workers: int = typer.Option(
        0, "--workers", min=0, help="Processes (0 = one per CPU core); results do not depend on it."
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="Base seed; each scan derives its own from (seed, id)."),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
) -> None:
    """Sample training data from fitted scans; unchanged scans are reused from the cache (exit 1 if any was skipped)."""
    from pipeline.data.prepare import REPORT_NAME, PrepareSettings, prepare_dataset

    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: --out: expected a folder, found a file")
    settings = PrepareSettings(points=points, seed=seed)
    result = prepare_dataset(
        dataset,
        out,
        settings,
        workers=workers or os.cpu_count() or 1,
        head_model=flame_model,
        progress=True,
        on_message=lambda line: console.print(line, markup=False, highlight=False, soft_wrap=True),
    )
    for skip in result.skipped:
        console.print(f"skipped {skip.line}", markup=False, highlight=False, soft_wrap=True)
    console.print(
        f"prepared {len(result.prepared)}, reused {len(result.reused)} unchanged, skipped {len(result.skipped)} "
        f"→ {out} ({result.seconds:.1f} s)",
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
    if result.skipped:
        raise WorkFailed(f"{len(result.skipped)} scan(s) skipped; reasons in {out / REPORT_NAME}")


def register(app: typer.Typer) -> None:
    """Add ``prepare`` to the ``ganhead data`` app."""
    app.command("prepare")(prepare)
