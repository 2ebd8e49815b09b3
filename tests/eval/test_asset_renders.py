"""Frontal renders of delivered assets for `ganhead eval generate --assets`."""

from __future__ import annotations

import numpy as np
from PIL import Image

import exporters.usd  # noqa: F401  (registers the schema before any stage exists)
from exporters.usd import export_usd
from pipeline.eval.asset_renders import asset_sheet, find_assets, frontal_render
from pipeline.head_asset import head_asset
from pipeline.model.head_model import load_head_model


def test_delivered_assets_are_found_and_rendered_face_on(tmp_path):
    asset = head_asset(load_head_model(), tmp_path / "run" / "a0" / "textures", asset_id="a0", texture_size=128)
    export_usd(asset, tmp_path / "run" / "a0" / "a0.usdc")
    (tmp_path / "run" / ".cache" / "x").mkdir(parents=True)
    (tmp_path / "run" / ".cache" / "x" / "x.usda").write_text("#usda 1.0\n")
    (tmp_path / "run" / "a0" / "extra.usda").write_text("#usda 1.0\n")  # not <id>/<id>.usd*
    paths = find_assets(tmp_path / "run")
    assert [p.name for p in paths] == ["a0.usdc"]
    image = frontal_render(paths[0], size=128)
    assert image.shape == (128, 128, 3)
    corner, centre = image[:8, :8].reshape(-1, 3).mean(axis=0), image[56:72, 56:72].reshape(-1, 3).mean(axis=0)
    assert centre[0] > centre[2] + 20 and np.abs(corner - centre).max() > 20  # skin in the middle, backdrop around
    # face on: the render is nearly mirror-symmetric, a three-quarter view is not
    mirrored = image[:, ::-1].astype(float)
    assert np.abs(image.astype(float) - mirrored).mean() < 12
    sheet = asset_sheet(paths, tmp_path / "sheet.png", size=128)
    assert Image.open(sheet).size[0] >= 128
