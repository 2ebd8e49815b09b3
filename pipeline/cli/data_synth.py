"""``ganhead data synth|sheet|fit-flame``: synthetic scans, a contact sheet of a dataset, FLAME-layout fitting."""

from __future__ import annotations

import os
from pathlib import Path

import typer

from pipeline.cli._common import console
from pipeline.errors import UserError, WorkFailed

FLAME_MODEL_HELP = "Head model (.pkl FLAME or .npz); default: $FLAME_MODEL_PATH, then the embedded model."


def _say(line: str) -> None:
    console.print(line, markup=False, highlight=False, soft_wrap=True)


def _families(text: str) -> tuple[str, ...]:
    from pipeline.data.synth.params import HAIR_FAMILIES

    names = tuple(dict.fromkeys(n.strip() for n in text.split(",") if n.strip()))
    bad = [n for n in names if n not in HAIR_FAMILIES]
    if bad or not names:
        raise UserError(
            f"--hair: unknown family {', '.join(bad) or '(none)'}; expected some of {','.join(HAIR_FAMILIES)}"
        )
    return names


def synth(
    out: Path = typer.Option(
        ..., "--out", help="Dataset folder: DIR/index.csv, DIR/<id>/<id>.ply|obj, <id>_flame.npz."
    ),
    identities: int = typer.Option(4, "--identities", min=1, max=100_000, help="Number of people."),
    expressions: int = typer.Option(
        3, "--expressions", min=1, max=99, help="Expressions per person (the first is neutral)."
    ),
    seed: int = typer.Option(
        0, "--seed", min=0, help="Dataset seed; each scan derives its own from (seed, identity, expression)."
    ),
    resolution: int = typer.Option(
        128, "--resolution", min=16, max=1024, help="Marching-cubes voxels along the bust's longest side."
    ),
    workers: int = typer.Option(
        0, "--workers", min=0, help="Processes (0 = one per CPU core); the files do not depend on it."
    ),
    fmt: str = typer.Option("ply", "--format", help="ply (vertex colours) or obj (+ mtl + UV texture png)."),
    hair: str = typer.Option(
        "buzz,short,side_part,bob,long,bun,ponytail,curly,bald",
        "--hair",
        help="Hair families to draw from (comma-separated).",
    ),
    texture_size: int = typer.Option(1024, "--texture-size", min=64, max=8192, help="Texture size for --format obj."),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
) -> None:
    """Generate textured, watertight synthetic bust scans with known FLAME parameters (exit 1 if any failed)."""
    from pipeline.data.synth.dataset import SynthSettings, synth_dataset
    from pipeline.model.head_model import load_head_model

    if fmt not in ("ply", "obj"):
        raise UserError(f"--format: expected ply or obj, got {fmt!r}")
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: --out: expected a folder, found a file")
    settings = SynthSettings(identities, expressions, seed, resolution, fmt, _families(hair), texture_size)
    model = load_head_model(flame_model)
    report = synth_dataset(out, settings, model, workers=workers or os.cpu_count() or 1, progress=True)
    for rec in report.failed:
        _say(f"failed {rec.id}: {rec.error}")
    done = len(report.records) - len(report.failed)
    rate = 60.0 * done / max(report.seconds, 1e-9)
    _say(f"wrote {done} scans → {out} ({report.seconds:.1f} s, {rate:.1f} scans/min)")
    if report.failed:
        raise WorkFailed(f"{len(report.failed)} scan(s) failed; see {out / 'synth.json'}")


def sheet(
    dataset: Path = typer.Argument(..., help="Dataset folder (ours or the FaceVerse layout)."),
    out: Path = typer.Option(..., "--out", help="Output PNG."),
    columns: int = typer.Option(6, "--columns", min=1, max=32, help="Tiles per row."),
    limit: int = typer.Option(48, "--limit", min=1, max=1024, help="At most this many scans (dataset order)."),
    size: int = typer.Option(256, "--size", min=64, max=1024, help="Tile size in pixels."),
    yaw: float = typer.Option(25.0, "--yaw", min=-180.0, max=180.0, help="View direction about +Y, degrees."),
) -> None:
    """Render a contact sheet of a dataset's scans (headless CPU renderer; exit 1 if some scans could not be read)."""
    from pipeline.data.scans import iter_dataset
    from pipeline.render import contact_sheet, frame_head, render_mesh, save_png

    if out.suffix.lower() != ".png":
        raise UserError(f"{out}: --out: expected a .png file name")
    if not out.parent.is_dir():
        raise UserError(f"{out.parent}: --out: folder not found")
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from pipeline.data.scans import list_dataset

    total = min(limit, len(list_dataset(dataset).entries))
    images, labels, skipped = [], [], []
    with Progress(TextColumn("sheet"), BarColumn(), MofNCompleteColumn(), console=console) as bar:
        job = bar.add_task("sheet", total=total)
        for item in iter_dataset(dataset, check_inside=False):
            if len(images) >= limit:
                break
            if item.scan is None:
                skipped.append(item.skipped.line if item.skipped else item.id)
                continue
            scan = item.scan
            kwargs: dict = {}
            if scan.texture is not None and scan.uvs is not None:
                kwargs = {"texture": scan.texture, "uvs": scan.uvs, "uv_faces": scan.uv_faces}
            elif scan.vertex_colors is not None:
                kwargs = {"vertex_colors": scan.vertex_colors}
            camera = frame_head(scan.vertices, yaw_deg=yaw)
            images.append(render_mesh(scan.vertices, scan.faces, camera=camera, size=(size, size), **kwargs))
            entry = item.entry
            extra = " ".join(x for x in (entry.hair_family, entry.expression) if x) if entry else ""
            labels.append(f"{item.id} {extra}".strip())
            bar.advance(job)
    for line in skipped:
        _say(f"skipped {line}")
    if not images:
        raise UserError(f"{dataset}: no readable scans to show")
    save_png(out, contact_sheet(images, labels, columns=columns, title=f"{dataset.name}: {len(images)} scans"))
    _say(f"wrote {out} ({len(images)} scans)")
    if skipped:
        raise WorkFailed(f"{len(skipped)} scan(s) could not be read")


def fit_flame(
    dataset: Path = typer.Argument(..., help="Dataset folder (ours or the FaceVerse layout)."),
    workers: int = typer.Option(
        0, "--workers", min=0, help="Processes (0 = one per CPU core); results do not depend on it."
    ),
    iterations: int = typer.Option(400, "--iterations", min=10, max=100_000, help="Optimisation steps per scan."),
    refit: bool = typer.Option(
        False, "--refit", help="Also fit scans that already have FLAME parameters (overwrites)."
    ),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
) -> None:
    """Estimate β, ψ, θ, scale and translation of scans without parameters (<id>_flame.npz, fit_report.json)."""
    from pipeline.data.fit_flame import REPORT_NAME, fit_dataset
    from pipeline.model.head_model import load_head_model

    model = load_head_model(flame_model)
    report = fit_dataset(
        dataset, model, iterations=iterations, workers=workers or os.cpu_count() or 1, refit=refit, progress=True
    )
    for rec in report.records:
        if rec.status == "skipped":
            _say(f"skipped {rec.reason}")
    kept = sum(r.status == "kept" for r in report.records)
    fitted = report.fitted
    mean = sum(r.face_mm or 0.0 for r in fitted) / len(fitted) if fitted else float("nan")
    _say(
        f"fitted {len(fitted)} (mean face-to-model distance {mean:.2f} mm), kept {kept} with parameters, "
        f"skipped {len(report.skipped)} → {dataset / REPORT_NAME} ({report.seconds:.1f} s)"
    )
    if report.skipped:
        raise WorkFailed(f"{len(report.skipped)} scan(s) skipped; reasons in {dataset / REPORT_NAME}")


def register(app: typer.Typer) -> None:
    """Add ``synth``, ``sheet`` and ``fit-flame`` to the ``ganhead data`` app."""
    app.command("synth")(synth)
    app.command("sheet")(sheet)
    app.command("fit-flame")(fit_flame)
