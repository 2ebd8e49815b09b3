"""Fit mode: the asset's colours and detail normals come from the scan itself."""

from __future__ import annotations

import numpy as np

from pipeline.build.scan_albedo import ScanSamples, project_scan
from pipeline.model.flame import canonical_pose
from pipeline.model.ganhead import GANHead
from pipeline.model.tiny_head import tiny_head_model


def test_scan_colours_and_normals_land_on_the_canonical_surface():
    model = GANHead.from_preset("small", 1, head_model=tiny_head_model())
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(40000, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    centre_m = np.asarray(model.frame.to_metres(np.zeros(3)), np.float64)
    scan_m = centre_m + 0.08 * direction  # an 8 cm ball in the scan's pose (metres)
    colours = np.where(direction[:, :1] > 0, [230, 20, 20], [20, 20, 230]).astype(np.uint8)
    samples = ScanSamples(scan_m.astype(np.float32), colours, direction.astype(np.float32))
    # the avatar's vertices: on the ball, plus a few 2 cm outside it that the scan does not show
    probe = rng.normal(size=(200, 3))
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    on = centre_m + 0.08 * probe
    off = centre_m + 0.10 * probe[:20]
    points = np.asarray(model.frame.to_model(np.vstack([on, off])), np.float32)
    grey = np.full((len(points), 3), 0.5, np.float32)
    up = np.tile([0.0, 1.0, 0.0], (len(points), 1)).astype(np.float32)
    pose = canonical_pose(1).numpy()[0]  # the scan in the canonical pose: skinning is the identity
    rgb, normals, share = project_scan(model, np.zeros(100), np.zeros(50), pose, points, grey, up, samples)
    expected = np.where(probe[:, :1] > 0, [230 / 255, 20 / 255, 20 / 255], [20 / 255, 20 / 255, 230 / 255])
    close = np.abs(probe[:, 0]) > 0.1  # away from the colour border
    assert np.abs(rgb[:200][close] - expected[close]).max() < 0.05
    assert np.allclose(rgb[200:], 0.5)  # farther than 4 mm from the scan: the model's colour
    assert (np.einsum("nc,nc->n", normals[:200], probe) > 0.97).all()
    assert share == np.float64(200 / 220)
