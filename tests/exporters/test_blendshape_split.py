"""Split (_pos/_neg) blendshape weights: every weight in [0, 1], same deformation as signed weights."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd

import exporters.usd  # noqa: F401  (registers the schema before any stage exists)
from exporters.usd import export_usd
from exporters.usd.anim import source_weights
from exporters.usd.blendshape_split import (
    POSE_DIAGONAL,
    POSE_DIAGONAL_SCALE,
    POSE_SCALE,
    export_shapes,
    source_of,
    split_scales,
    split_weights,
)
from pipeline.animation.sequence import FlameSequence
from pipeline.geometry.skinning import apply_blendshapes
from pipeline.testing.toy_asset import toy_asset


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    return toy_asset(tmp_path_factory.mktemp("tex"), lod_subdivisions=(2,))


def _deform(points: np.ndarray, shapes, weights: np.ndarray) -> np.ndarray:
    out = points.astype(np.float64).copy()
    for shape, w in zip(shapes, weights, strict=True):
        np.add.at(out, shape.point_indices, w * shape.offsets.astype(np.float64))
    return out


def test_split_mode_names_scales_and_keeps_arkit_single(asset):
    shapes = asset.lods[0].blendshapes
    written = export_shapes(shapes, "split", split_scales(shapes, asset.rig_maps))
    names = [s.name for s in written]
    # pose_00 is the neck's R_xx − 1 <= 0: its _pos half could never get a weight and is not written
    assert names == ["exp_00_pos", "exp_00_neg", "exp_01_pos", "exp_01_neg", "exp_02_pos", "exp_02_neg",
                     "pose_00_neg", "jawOpen"]  # fmt: skip
    by_name = {s.name: s for s in written}
    assert by_name["pose_00_neg"].scale == -POSE_DIAGONAL_SCALE
    assert by_name["exp_01_pos"].scale > 0 > by_name["exp_01_neg"].scale
    assert by_name["jawOpen"].scale == 1.0
    np.testing.assert_array_equal(by_name["jawOpen"].offsets, asset.lods[0].blendshape("jawOpen").offsets)
    assert [source_of(n, "split") for n in names][:2] == ["exp_00", "exp_00"]
    signed = export_shapes(shapes, "signed")
    assert [s.name for s in signed] == [s.name for s in shapes] and all(s.scale == 1.0 for s in signed)


def test_split_weights_stay_in_unit_range_and_reproduce_signed_deformation(asset):
    lod = asset.lods[0]
    rng = np.random.default_rng(7)
    frames = 40
    psi = rng.uniform(-3.0, 3.0, (frames, 50))
    theta = rng.normal(0.0, 0.8, (frames, 15))  # large rotations: R − I entries far from 0
    seq = FlameSequence(theta, psi, 30.0)
    src = source_weights(seq)
    written = export_shapes(lod.blendshapes, "split", split_scales(lod.blendshapes, asset.rig_maps, src))
    w = split_weights(src, [s.name for s in written], [s.source for s in written], [s.scale for s in written])
    assert w.shape == (frames, len(written))
    assert w.min() >= 0.0 and w.max() <= 1.0 + 1e-12
    # the signed part of the toy (no ARKit weights in a FLAME sequence)
    signed_names = [s.name for s in lod.blendshapes if s.group != "arkit"]
    for f in (0, 13, 39):
        signed = apply_blendshapes(lod, {n: float(src[n][f]) for n in signed_names})
        split = _deform(lod.points, written, w[f])
        assert np.abs(split - signed).max() < 1e-6


def test_pose_scales_are_the_exact_reach_of_every_rotation():
    rng = np.random.default_rng(3)
    theta = rng.uniform(-np.pi, np.pi, (400, 15))
    curves = source_weights(FlameSequence(theta, np.zeros((400, 50)), 1.0))
    pose = {int(k[5:]): v for k, v in curves.items() if k.startswith("pose")}
    diagonal = np.concatenate([v for k, v in pose.items() if k % 9 in POSE_DIAGONAL])
    off = np.concatenate([v for k, v in pose.items() if k % 9 not in POSE_DIAGONAL])
    assert diagonal.max() <= 1e-12 and diagonal.min() >= -POSE_DIAGONAL_SCALE and diagonal.min() < -1.5
    assert np.abs(off).max() <= POSE_SCALE and np.abs(off).max() > 0.95  # the scales are reached, not loose


def test_scales_cover_rig_map_reach_and_known_animation(asset):
    shapes = asset.lods[0].blendshapes
    maps = asset.rig_maps
    boosted = type(maps)(maps.arkit_names, maps.arkit_to_expression.copy(), maps.arkit_to_pose)
    boosted.arkit_to_expression[:5, 1] = 1.5  # five units push ψ_1 up to 7.5 together
    scales = split_scales(shapes, boosted, {"exp_02": np.array([-4.2, 0.5])})
    assert scales["exp_01"][0] >= 7.5 and scales["exp_01"][1] == pytest.approx(3.0)
    assert scales["exp_02"][1] >= 4.2 and scales["exp_02"][0] == pytest.approx(3.0)
    assert "jawOpen" not in scales


def test_split_usd_animation_weights_in_unit_range(asset, tmp_path):
    rng = np.random.default_rng(11)
    seq = FlameSequence(rng.normal(0, 0.4, (6, 15)), rng.normal(0, 2.0, (6, 50)), 24.0)
    path = export_usd(asset, tmp_path / "a.usda", animation=seq)
    stage = Usd.Stage.Open(str(path))
    anim = stage.GetPrimAtPath("/toy/Skel/Anim")
    attr = anim.GetAttribute("blendShapeWeights")
    samples = [np.asarray(attr.Get(t)) for t in attr.GetTimeSamples()]
    assert len(samples) == 6
    assert all(s.min() >= 0.0 and s.max() <= 1.0 for s in samples)
    assert max(s.max() for s in samples) > 0.1  # the weights actually animate
