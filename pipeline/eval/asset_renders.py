"""Frontal renders of delivered assets: what an artist sees after importing lod0, face on.

Each exported ``.usd*`` is read back exactly as the preview stage reads it
(`pipeline.stages.preview.read_lod0`: every part mesh of the ``lod0`` variant with its bound
albedo) and drawn from the front by the headless rasteriser, framed on the head, at ``size``²
pixels. The sheet puts them side by side with the asset ids.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
ASSET_SHEET_NAME = "assets_front.png"


def find_assets(folder: str | Path) -> list[Path]:
    """The exported USD assets under ``folder`` (``<id>/<id>.usd*``, sorted; caches and crowd files skipped)."""
    root = Path(folder)
    found = []
    for path in sorted(root.rglob("*")):
        if path.suffix.lower() not in USD_SUFFIXES or not path.is_file():
            continue
        if any(part.startswith(".") for part in path.relative_to(root).parts):
            continue
        if path.stem == path.parent.name:
            found.append(path)
    return found


def frontal_render(usd_path: Path, size: int = 512) -> np.ndarray:
    """(size, size, 3) uint8 sRGB frontal render of an asset's lod0 (every part, textured)."""
    from pipeline.render.camera import frame_head
    from pipeline.render.raster import render_mesh
    from pipeline.stages.preview import read_lod0

    lod0 = read_lod0(usd_path)
    points = lod0["points"]
    return render_mesh(
        points,
        lod0["faces"],
        uvs=lod0["uvs"],
        uv_faces=lod0["uv_faces"],
        texture=lod0["texture"],
        camera=frame_head(points, yaw_deg=0.0),
        size=(size, size),
    )


def asset_sheet(paths: list[Path], out_png: Path, size: int = 512, columns: int = 4) -> Path:
    """Render every asset frontally and save the contact sheet to ``out_png``."""
    from pipeline.render.sheet import contact_sheet, save_png

    images = [frontal_render(p, size) for p in paths]
    sheet = contact_sheet(images, labels=[p.stem for p in paths], columns=min(columns, max(len(images), 1)))
    return save_png(out_png, sheet)
