"""``ganhead eval fit|generate``: the model's quality, comparable with the paper.

Register with ``app.add_typer(eval.app, name="eval")`` (import it as ``from pipeline.cli import eval as
eval_cli`` to leave the builtin alone).

- ``ganhead eval fit --scans DIR --out REPORT_DIR [--checkpoint PATH] [--points N] [--limit K]
  [--flame-only]``: fit the FLAME-layout head model alone and GANHead to each scan and write
  ``REPORT_DIR/report.json``, ``table.md``, ``<id>/compare.png``, ``<id>/flame_fit.ply`` and
  ``<id>/ganhead_fit.ply`` (`pipeline.eval.fit_eval`).
- ``ganhead eval generate --count N [--heldout DIR] --out REPORT_DIR [--checkpoint PATH]``:
  diversity, coverage of a held-out set and animation checks, ``generate.json``, ``generate.md``,
  ``samples.png`` (`pipeline.eval.generate_eval`).

Without ``--checkpoint`` the embedded checkpoint is used; when there is none, the command stops
with one line naming the missing file (``fit`` offers ``--flame-only``). Exit 0 when everything
was evaluated, 1 when a scan, a column or a sample failed (the report is still written), 2 on bad
usage or input.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from pipeline.cli._common import console
from pipeline.config import config_default, config_help
from pipeline.errors import UserError, WorkFailed

app = typer.Typer(
    help="Evaluate the model: the scan-fitting table (fit) and generation metrics (generate).", no_args_is_help=True
)

FLAME_MODEL_HELP = "Head model (.pkl FLAME or .npz); default: $FLAME_MODEL_PATH, then the embedded one."
CHECKPOINT_HELP = "GANHead checkpoint (.safetensors); default: the embedded one."


def _say(line: str) -> None:
    console.print(line, markup=False, highlight=False, soft_wrap=True)


def checkpoint_path(checkpoint: Path | None, flame_only_hint: bool) -> Path:
    """The checkpoint to use, or a one-line `UserError` naming the missing file.

    Args:
        checkpoint: ``--checkpoint``, or None for the embedded one.
        flame_only_hint: mention ``--flame-only`` (``eval fit``).
    """
    from pipeline.model.checkpoint import EMBEDDED_CHECKPOINT

    path = checkpoint if checkpoint is not None else EMBEDDED_CHECKPOINT
    if path.is_file():
        return path
    what = "--checkpoint file not found" if checkpoint is not None else "no embedded GANHead checkpoint"
    consequence = "the GANHead column cannot be computed" if flame_only_hint else "there is no model to sample"
    alternative = ", or --flame-only to run the FLAME column alone" if flame_only_hint else ""
    raise UserError(
        f"{path}: {what}, so {consequence}; pass --checkpoint PATH (make one with `ganhead train --stage 1` "
        f"and `--stage 2`){alternative}"
    )


def _threads(threads: int) -> None:
    from pipeline.cli.train import set_threads

    set_threads(threads)


def _cells(m: dict[str, Any] | None) -> str:
    if m is None:
        return "n/a"
    parts = []
    for key, name, digits in (("chamfer_x100", "CD", 3), ("fscore_005", "F@.05", 1), ("color", "col", 4)):
        value = m.get(key)
        parts.append(f"{name} {'n/a' if value is None else format(value, f'.{digits}f')}")
    return " ".join(parts)


_FIT_HELP = """Fit (a) the FLAME-layout head model alone and (b) GANHead (paper eq. 16) to every scan of
DIR and compare each fit with the scan (normalised by the scan's bbox, cropped above its bust cut):
Chamfer x10^2, F-score at 0.05 and 0.01, colour distance, for the full avatar and the face region.
Writes REPORT_DIR/report.json, table.md (laid out like the paper's Table 2), <id>/compare.png and
the fitted surfaces in the scan's own frame and units, <id>/flame_fit.ply and <id>/ganhead_fit.ply."""


@app.command("fit", help=_FIT_HELP, short_help="Scan fitting: FLAME-layout fit vs GANHead fit, the paper's Table 2.")
def fit(
    scans: Path = typer.Option(..., "--scans", help="Dataset folder (index.csv + <id>/<id>.ply|obj, or FaceVerse)."),
    out: Path = typer.Option(..., "--out", help="Report folder: report.json, table.md, <id>/..."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help=CHECKPOINT_HELP),
    flame_only: bool = typer.Option(False, "--flame-only", help="Only the FLAME column; no checkpoint needed."),
    points: int = typer.Option(100_000, "--points", min=100, help="Metric samples per surface (CI: 10000)."),
    limit: int | None = typer.Option(None, "--limit", min=1, help="Evaluate only the first K scans."),
    flame_iterations: int = typer.Option(
        config_default("fit.flame_iterations"), "--flame-iterations", min=10, help=config_help("fit.flame_iterations")
    ),
    steps: int = typer.Option(config_default("fit.steps"), "--steps", min=0, help=config_help("fit.steps")),
    appearance_steps: int = typer.Option(
        config_default("fit.appearance_steps"), "--appearance-steps", min=0, help=config_help("fit.appearance_steps")
    ),
    fit_points: int = typer.Option(
        config_default("fit.points"), "--fit-points", min=100, help=config_help("fit.points")
    ),
    fit_batch: int = typer.Option(config_default("fit.batch"), "--fit-batch", min=16, help=config_help("fit.batch")),
    resolution: int = typer.Option(
        config_default("extract.resolution"), "--resolution", min=16, max=512, help=config_help("extract.resolution")
    ),
    picture_size: int = typer.Option(256, "--picture-size", min=32, max=1024, help="Pixels per picture tile."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the fits' sample draws."),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
    threads: int = typer.Option(0, "--threads", min=0, help="Torch CPU threads (0 = torch's default)."),
) -> None:
    from rich.table import Table

    from pipeline.eval.fit_eval import METHODS, FitEvalSettings, evaluate_fits
    from pipeline.model.checkpoint import load_trained
    from pipeline.model.fitting import FitConfig
    from pipeline.model.head_model import load_head_model

    _threads(threads)
    if not scans.is_dir():
        raise UserError(f"{scans}: --scans: dataset folder not found")
    path = None if flame_only else checkpoint_path(checkpoint, flame_only_hint=True)
    head = load_head_model(flame_model)
    trained = None if path is None else load_trained(path, head)
    config = FitConfig(
        steps_geometry=steps,
        steps_appearance=appearance_steps,
        near=fit_batch,
        uniform=max(1, fit_batch // 8),
        surface=fit_batch,
        surface_pool=4 * fit_batch,
        eval_points=2 * fit_batch,
        seed=seed,
    )
    settings = FitEvalSettings(
        points=points,
        flame_iterations=flame_iterations,
        fit_points=fit_points,
        fit=config,
        resolution=resolution,
        picture_size=picture_size,
        limit=limit,
        seed=seed,
    )

    def on_scan(result: Any) -> None:
        rec = result.record
        cols = "; ".join(f"{m}: full {_cells(rec['full'][m])}, face {_cells(rec['face'][m])}" for m in METHODS)
        _say(f"{rec['id']}: {cols} ({rec['seconds']['total']:.0f} s)")

    report = evaluate_fits(scans, out, head, trained, settings, on_scan=on_scan)
    mean = report.document["mean"]
    table = Table(title=f"ganhead eval fit: mean over {mean['scans']} scan(s)")
    for col in ("method", "region", "Chamfer x100", "F@0.05", "F@0.01", "colour"):
        table.add_column(col, justify="left" if col in ("method", "region") else "right")
    for m in METHODS:
        for region in ("full", "face"):
            values = mean[region][m] or {}
            row = []
            for key, digits in (("chamfer_x100", 3), ("fscore_005", 1), ("fscore_001", 1), ("color", 4)):
                v = values.get(key)
                row.append("n/a" if v is None else f"{v:.{digits}f}")
            table.add_row(m, region, *row)
    console.print(table)
    _say(f"report: {out / 'report.json'}, {out / 'table.md'}")
    if report.failed:
        raise WorkFailed(f"{len(report.failed)} scan(s) or column(s) could not be evaluated: {report.failed[0]}")


_GENERATE_HELP = """Sample --count avatars from a trained GANHead and measure diversity (mean pairwise
Chamfer), coverage of a held-out synthetic set (nearest-sample Chamfer, each sample posed like the
scan; --heldout), and animation checks: the mouth opens with the jaw, and expressions move the
face and not the hair. Writes REPORT_DIR/generate.json, generate.md and samples.png."""


@app.command(
    "generate", help=_GENERATE_HELP, short_help="Samples: diversity, coverage of a held-out set, animation checks."
)
def generate(
    out: Path = typer.Option(..., "--out", help="Report folder: generate.json, generate.md, samples.png."),
    count: int = typer.Option(8, "--count", min=1, max=256, help="Avatars to sample."),
    heldout: Path | None = typer.Option(None, "--heldout", help="Held-out dataset folder for coverage."),
    checkpoint: Path | None = typer.Option(None, "--checkpoint", help=CHECKPOINT_HELP),
    seed: int = typer.Option(0, "--seed", min=0, help="Sampling seed."),
    truncation: float = typer.Option(
        config_default("source.truncation"), "--truncation", min=0.0, help=config_help("source.truncation")
    ),
    sampler: str = typer.Option(config_default("source.sampler"), "--sampler", help=config_help("source.sampler")),
    points: int = typer.Option(100_000, "--points", min=100, help="Metric samples per surface (CI: 10000)."),
    resolution: int = typer.Option(80, "--resolution", min=16, max=256, help="Grid samples per axis of each mesh."),
    jaw_open: float = typer.Option(0.3, "--jaw-open", min=0.01, max=1.0, help="Jaw opening of the mouth check, rad."),
    mouth_weights: str = typer.Option(
        config_default("rig.mouth_weights"), "--mouth-weights", help=config_help("rig.mouth_weights")
    ),
    picture_size: int = typer.Option(192, "--picture-size", min=32, max=1024, help="Pixels per sheet tile."),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
    threads: int = typer.Option(0, "--threads", min=0, help="Torch CPU threads (0 = torch's default)."),
    assets: Path | None = typer.Option(
        None,
        "--assets",
        help="A `ganhead run` output folder: also render its delivered lod0 assets from the front "
        "(REPORT_DIR/assets_front.png, 512² per asset).",
    ),
    dataset: Path | None = typer.Option(
        None,
        "--dataset",
        help="The training dataset (synth.json): hair families and skin tones by nearest training scan.",
    ),
) -> None:
    from pipeline.eval.generate_eval import GenerateSettings, evaluate_generation
    from pipeline.model.checkpoint import load_trained
    from pipeline.model.head_model import load_head_model

    _threads(threads)
    if heldout is not None and not heldout.is_dir():
        raise UserError(f"{heldout}: --heldout: dataset folder not found")
    if assets is not None and not assets.is_dir():
        raise UserError(f"{assets}: --assets: run folder not found")
    if mouth_weights not in ("template", "learned"):
        raise UserError(f"--mouth-weights: expected template or learned, got {mouth_weights!r}")
    path = checkpoint_path(checkpoint, flame_only_hint=False)
    head = load_head_model(flame_model)
    trained = load_trained(path, head)
    settings = GenerateSettings(
        count=count,
        seed=seed,
        truncation=truncation,
        sampler=sampler,
        points=points,
        resolution=resolution,
        jaw_open=jaw_open,
        picture_size=picture_size,
        mouth_weights=mouth_weights,
    )
    if dataset is not None and not (dataset / "synth.json").is_file():
        raise UserError(f"{dataset}: --dataset: no synth.json (the folder `ganhead data synth` wrote)")
    report = evaluate_generation(trained, head, out, settings, heldout, assets, dataset)
    doc = report.document
    div, anim, cov = doc["diversity"], doc["animation"], doc["coverage"]
    n = len(anim["samples"])

    def num(stats: dict[str, Any], digits: int) -> str:
        return "n/a" if stats["mean"] is None else f"{stats['mean']:.{digits}f}"

    _say(f"diversity: mean pair Chamfer x100 {num(div['chamfer_x100'], 3)} over {div['pairs']} pairs")
    if cov is not None:
        _say(f"coverage: mean nearest-sample Chamfer x100 {num(cov['chamfer_x100'], 3)} over {len(cov['scans'])} scans")
    _say(
        f"animation: mouth {anim['mouth_passed']}/{n} (opening {num(anim['opening_mm'], 2)} mm), expression "
        f"{anim['expression_passed']}/{n} (face {num(anim['face_mm'], 2)} mm, hair {num(anim['hair_mm'], 2)} mm)"
    )
    if doc.get("variety"):
        v = doc["variety"]
        _say(
            f"variety: hair {v['hair_families']} (missing: {v['hair_families_missing'] or 'none'}); skin luminance "
            f"span {v['skin_luminance']['span_ratio']:.2f} of the data's"
        )
    if doc.get("assets"):
        _say(f"assets: {len(doc['assets']['files'])} rendered from the front → {out / doc['assets']['sheet']}")
    _say(f"report: {out / 'generate.json'}, {out / 'generate.md'}")
    if report.failed:
        raise WorkFailed(f"{len(report.failed)} sample(s) had no surface: {report.failed[0]}")
