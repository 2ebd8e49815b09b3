"""A contact sheet of random identities and expressions of the FLAME-layout head model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rich.progress import Progress

from pipeline.model.flame import FlameLayer
from pipeline.model.head_mesh import posed_vertices, vertex_colors
from pipeline.model.head_model import load_head_model
from pipeline.model.head_params import HeadParams, make_head_params
from pipeline.model.skin_tones import SKIN_TONES
from pipeline.render.camera import frame_head
from pipeline.render.raster import render_mesh
from pipeline.render.sheet import contact_sheet, save_png


def sheet_params(count: int, seed: int) -> list[tuple[HeadParams, str]]:
    """Parameters and labels of the sheet: the template first, then random heads.

    Every other random head also gets a random expression and jaw opening, so the sheet shows
    identity and expression variety side by side.
    """
    rng = np.random.default_rng(seed)
    out = [(make_head_params(), "template")]
    for i in range(1, count):
        betas_seed = int(rng.integers(2**31))
        if i % 2 == 0:
            jaw = float(rng.uniform(0.0, 0.3))
            params = make_head_params(betas_seed, int(rng.integers(2**31)), jaw, expression_scale=1.0)
            label = f"id {betas_seed % 1000} + expr, jaw {jaw:.2f}"
        else:
            params = make_head_params(betas_seed)
            label = f"id {betas_seed % 1000}"
        out.append((params, label))
    return out[:count]


def render_head_sheet(
    out: Path,
    count: int = 12,
    seed: int = 0,
    size: int = 256,
    columns: int = 4,
    flame_model: Path | None = None,
    yaw_deg: float = 25.0,
) -> Path:
    """Render ``count`` heads into one PNG at ``out`` (atomically); returns the path."""
    model = load_head_model(flame_model)
    layer = FlameLayer(model)
    entries = sheet_params(count, seed)
    vertices = posed_vertices(layer, [p for p, _ in entries])
    tiles = []
    with Progress(transient=True) as progress:
        task = progress.add_task("rendering heads", total=count)
        for i, verts in enumerate(vertices):
            colors = vertex_colors(model, SKIN_TONES[i % len(SKIN_TONES)])
            camera = frame_head(verts, yaw_deg=yaw_deg if i % 2 == 0 else -yaw_deg)
            tiles.append(render_mesh(verts, model.faces, vertex_colors=colors, camera=camera, size=(size, size)))
            progress.advance(task)
    title = f"head model: {Path(model.source.split(' ')[0]).name}"
    sheet = contact_sheet(tiles, [label for _, label in entries], columns=columns, title=title)
    out.parent.mkdir(parents=True, exist_ok=True)
    return save_png(out, sheet)
