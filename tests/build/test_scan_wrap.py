"""Fit mode keeps the scan's shape: the extracted surface is laid onto the scan where it is near."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.build.fields import Eyeball
from pipeline.build.scan_albedo import ScanSamples
from pipeline.build.scan_wrap import WRAP_REACH_M, wrap_to_scan
from pipeline.geometry.extract import Surface
from pipeline.model.flame import canonical_pose
from pipeline.model.ganhead import GANHead
from pipeline.model.tiny_head import tiny_head_model

BALL_M = 0.08  # the scan: a ball of this radius (metres)


@pytest.fixture(scope="module")
def model() -> GANHead:
    return GANHead.from_preset("small", 1, head_model=tiny_head_model())


def _wrap(model: GANHead, surface_m: np.ndarray, faces: np.ndarray, part_ids: np.ndarray, eyes: list[Eyeball]):
    centre_m = np.asarray(model.frame.to_metres(np.zeros(3)), np.float64)
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(200_000, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    samples = ScanSamples(
        (centre_m + BALL_M * direction).astype(np.float32),
        np.full((len(direction), 3), 128, np.uint8),
        direction.astype(np.float32),
    )
    surface = Surface(
        points=np.asarray(model.frame.to_model(centre_m + surface_m), np.float32),
        faces=faces.astype(np.int32),
        part_ids=part_ids.astype(np.int32),
        part_names=("skin", "left_eye"),
        watertight=True,
        n_evaluations=0,
        n_dense=0,
        grid=None,  # type: ignore[arg-type]
    )
    pose = canonical_pose(1).numpy()[0]  # the scan in the canonical pose: skinning is the identity
    wrapped, report = wrap_to_scan(model, np.zeros(100), np.zeros(50), pose, surface, samples, eyes)
    return surface, wrapped, report, centre_m


def test_the_surface_lands_on_the_scan_where_near_and_keeps_eyes_lids_and_far_parts(model: GANHead):
    skin = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v = np.asarray(skin.vertices, np.float64)
    back = v[:, 2] < -0.7  # the back of the head lies 2.5 cm outside the scan: not shown by it
    radius = np.where(back, BALL_M + 0.025, BALL_M + 0.003)  # the rest of the skin 3 mm outside the ball
    skin_m = v * radius[:, None]
    eye = trimesh.creation.icosphere(subdivisions=3, radius=0.012)
    eye_centre_m = np.array([0.0, 0.0, BALL_M - 0.004])
    points_m = np.vstack([skin_m, np.asarray(eye.vertices) + eye_centre_m])
    faces = np.vstack([skin.faces, eye.faces + len(v)])
    part_ids = np.r_[np.zeros(len(skin.faces)), np.ones(len(eye.faces))]
    scale = model.frame.scale
    centre_m = np.asarray(model.frame.to_metres(np.zeros(3)), np.float64)
    eyeball = Eyeball(
        "left_eye", np.asarray(model.frame.to_model(centre_m + eye_centre_m)), 0.012 * scale, 3, np.zeros(3)
    )
    surface, wrapped, report, centre_m = _wrap(model, points_m, faces, part_ids, [eyeball])

    after_m = np.asarray(model.frame.to_metres(wrapped.points.astype(np.float64))) - centre_m
    gap_mm = (np.linalg.norm(after_m, axis=1) - BALL_M) * 1000
    eye_gap_m = np.linalg.norm(skin_m - eye_centre_m, axis=1) - 0.012
    height_m = skin_m[:, 1] - skin_m[:, 1].min()  # above the lowest skin, where a bust's flat cut lies
    free = (v[:, 2] > -0.6) & (eye_gap_m > 0.01) & (height_m > 0.03)  # away from eyeball, cliff and cut
    assert np.abs(gap_mm[: len(v)][free]).max() < 0.5  # 3 mm → on the scan
    assert np.abs(gap_mm[: len(v)][free]).mean() < 0.15
    # what the scan does not show (farther than the reach) keeps the model's surface: it is not
    # pulled onto the ball, and the offsets of the seen skin fade out within a few rings of the cliff
    far = back & (v[:, 2] < -0.8)
    assert 0.025 > WRAP_REACH_M
    assert gap_mm[: len(v)][far].min() > 22.0
    moved_mm = np.linalg.norm(wrapped.points - surface.points, axis=1) / scale * 1000
    assert moved_mm[: len(v)][far].max() < 2.5
    # the bust's cut stays where it was (the scan ends elsewhere; following its border would make it jagged)
    assert moved_mm[: len(v)][height_m < 0.005].max() < 0.05
    # the eyeball never moves, nor do the lids resting on it (skin within 2 mm of its sphere)
    assert np.array_equal(wrapped.points[len(v) :], surface.points[len(v) :])
    lids = eye_gap_m < 0.002
    assert lids.any() and moved_mm[: len(v)][lids].max() < 0.05
    # same faces and parts, no face turned over
    assert np.array_equal(wrapped.faces, surface.faces) and np.array_equal(wrapped.part_ids, surface.part_ids)
    before = np.cross(*(np.diff(surface.points[surface.faces].astype(np.float64), axis=1).transpose(1, 0, 2)))
    after = np.cross(*(np.diff(wrapped.points[wrapped.faces].astype(np.float64), axis=1).transpose(1, 0, 2)))
    assert (np.einsum("fc,fc->f", before, after) > 0).all()
    assert 0.5 < report.moved_fraction < 1.0 and 2.0 < report.p95_mm < 3.5 and report.turned_faces == 0
