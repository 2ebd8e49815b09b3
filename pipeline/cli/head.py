"""``ganhead head export|sheet``: look at the FLAME-layout head model."""

from __future__ import annotations

from pathlib import Path

import typer

from pipeline.cli._common import console
from pipeline.errors import UserError

app = typer.Typer(help="Export or render the FLAME-layout head model.", no_args_is_help=True)

FLAME_MODEL_HELP = "Head model (.pkl FLAME or .npz); default: $FLAME_MODEL_PATH, then the embedded model."


@app.command("export")
def export(
    out: Path = typer.Option(..., "--out", help="Output file: .ply, .obj or .usda."),
    betas_seed: int | None = typer.Option(None, "--betas-seed", help="Seed of a random identity β ~ N(0, I)."),
    expression_seed: int | None = typer.Option(None, "--expression-seed", help="Seed of a random ψ ~ N(0, I)."),
    jaw: float = typer.Option(0.0, "--jaw", help="Jaw opening in radians (0.3 ≈ 17°)."),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
) -> None:
    """Write the posed head model so a person can look at it (metres, Y up, face towards +Z)."""
    from pipeline.model.flame import FlameLayer
    from pipeline.model.head_mesh import posed_vertices, vertex_colors, write_mesh
    from pipeline.model.head_model import load_head_model
    from pipeline.model.head_params import make_head_params
    from pipeline.model.skin_tones import SKIN_TONES

    if out.suffix.lower() not in (".ply", ".obj", ".usda"):
        raise UserError(f"{out}: --out: expected a .ply, .obj or .usda file name")
    if not -1.0 <= jaw <= 1.0:
        raise UserError(f"--jaw: expected radians in [-1, 1], got {jaw}")
    model = load_head_model(flame_model)
    params = make_head_params(betas_seed, expression_seed, jaw)
    vertices = posed_vertices(FlameLayer(model), [params])[0]
    colors = vertex_colors(model, SKIN_TONES[0])
    if out.suffix.lower() == ".usda":
        from exporters.static_usd import write_static_usd

        write_static_usd(out, vertices, model.faces, colors, prim_name="Head")
    else:
        write_mesh(out, vertices, model.faces, colors)
    console.print(f"wrote {out} ({model.n_vertices} vertices, {len(model.faces)} faces, model {model.source})")


@app.command("sheet")
def sheet(
    out: Path = typer.Option(..., "--out", help="Output PNG."),
    count: int = typer.Option(12, "--count", min=1, max=64, help="Number of heads."),
    seed: int = typer.Option(0, "--seed", help="Seed of identities and expressions."),
    size: int = typer.Option(256, "--size", min=64, max=1024, help="Tile size in pixels."),
    columns: int = typer.Option(4, "--columns", min=1, max=16, help="Tiles per row."),
    flame_model: Path | None = typer.Option(None, "--flame-model", help=FLAME_MODEL_HELP),
) -> None:
    """Render a grid of random identities and expressions (headless, CPU)."""
    from pipeline.preview.head_sheet import render_head_sheet

    if out.suffix.lower() != ".png":
        raise UserError(f"{out}: --out: expected a .png file name")
    render_head_sheet(out, count=count, seed=seed, size=size, columns=columns, flame_model=flame_model)
    console.print(f"wrote {out} ({count} heads)")
