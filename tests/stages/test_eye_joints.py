"""The exported eye joints sit at the explicit eyeballs' centres, so gaze turns an eyeball in place."""

from __future__ import annotations

import types

import numpy as np
import trimesh

from pipeline.model.deformer import ModelFrame
from pipeline.stages._rigging import eye_joints_at_eyeballs


def test_eye_joints_move_to_the_seated_eyeballs_and_nothing_else_moves():
    frame = ModelFrame(scale=4.0, origin=(0.0, 0.02, 0.01))
    joints = np.array([[0, -0.1, 0], [0, -0.05, 0], [0, -0.03, 0.02], [0.03, 0.03, 0.06], [-0.03, 0.03, 0.06]], float)
    fields = types.SimpleNamespace(joints=joints, frame=frame)
    ball = trimesh.creation.uv_sphere(radius=0.0125 * 4.0, count=[24, 48])
    seated = {3: np.array([0.031, 0.029, 0.052]), 4: np.array([-0.029, 0.031, 0.050])}  # 8-10 mm behind J(β)
    skin = np.random.default_rng(0).normal(size=(500, 3)) * 0.2
    points = [skin]
    rigid = [np.full(len(skin), -1)]
    for joint, centre_m in seated.items():
        # decimated unevenly: the front half kept dense, so the mean of the vertices is not the centre
        v = np.asarray(ball.vertices)
        v = np.vstack([v, v[v[:, 2] > 0]]) + np.asarray(frame.to_model(centre_m))
        points.append(v)
        rigid.append(np.full(len(v), joint))
    out = eye_joints_at_eyeballs(fields, np.vstack(points), np.concatenate(rigid))
    for joint, centre_m in seated.items():
        assert np.allclose(out[joint], centre_m, atol=1e-9)
    assert np.array_equal(out[:3], joints[:3])
    assert np.array_equal(eye_joints_at_eyeballs(fields, skin, np.full(len(skin), -1)), joints)  # no eyeballs
    assert np.array_equal(eye_joints_at_eyeballs(fields, skin, None), joints)
