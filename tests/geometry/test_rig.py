"""Rig data from learned bases: skin weights, blendshape offsets in metres, skeleton, ARKit shapes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.asset import LodMesh, RigMaps
from pipeline.asset_names import ARKIT_NAMES
from pipeline.geometry.rig import (
    bind_points,
    canonical_pose,
    evaluate_bases,
    rig_lod,
    skeleton_from_joints,
)
from pipeline.geometry.skinning import pose_feature, skin_lod, skinning_transforms

SCALE = 6.0
JOINTS = np.array([[0.0, 0.0, 0.0], [0.0, 0.06, 0.0], [0.0, 0.09, 0.03], [0.032, 0.13, 0.07], [-0.032, 0.13, 0.07]])


def bases_fn(points: np.ndarray):
    """Smooth analytic W, E, P of model-frame points (model units per coefficient)."""
    p = np.asarray(points, dtype=np.float64)
    logits = -np.linalg.norm(p[:, None, :] / SCALE - JOINTS[None], axis=2) / 0.03
    w = np.exp(logits - logits.max(axis=1, keepdims=True))
    w /= w.sum(axis=1, keepdims=True)
    k = np.arange(50)
    e = 0.01 * np.sin(p[:, :, None] * (1.0 + k[None, None, :] / 7.0))
    i = np.arange(36)
    q = 0.005 * np.cos(p[:, None, :] * (1.0 + i[None, :, None] / 5.0))
    return w.astype(np.float32), e.astype(np.float32), q.astype(np.float32)


@pytest.fixture(scope="module")
def lod_points():
    sphere = trimesh.creation.icosphere(subdivisions=2)
    metres = np.asarray(sphere.vertices) * [0.08, 0.1, 0.09] + [0.0, 0.1, 0.02]
    return metres, np.asarray(sphere.faces, np.int32)


@pytest.fixture(scope="module")
def rig_maps():
    to_expr = np.zeros((52, 50), np.float32)
    to_pose = np.zeros((52, 15), np.float32)
    to_pose[ARKIT_NAMES.index("jawOpen"), 6] = 0.3
    to_expr[ARKIT_NAMES.index("jawOpen"), 3] = 0.5
    to_expr[ARKIT_NAMES.index("mouthSmileLeft"), 0] = 1.5
    return RigMaps(ARKIT_NAMES, to_expr, to_pose)


def _lod(rig, faces) -> LodMesh:
    return LodMesh(
        "lod0", rig.points, faces, np.zeros((1, 2), np.float32), np.zeros_like(faces),
        rig.joint_indices, rig.joint_weights, blendshapes=rig.blendshapes,
    )  # fmt: skip


def test_skin_weights_are_four_sorted_influences_summing_to_one(lod_points):
    metres, _ = lod_points
    bases = evaluate_bases(bases_fn, metres * SCALE, SCALE)
    rig = rig_lod(metres, bases, skeleton_from_joints(JOINTS))
    assert rig.joint_indices.shape == (len(metres), 4) and rig.joint_weights.shape == (len(metres), 4)
    np.testing.assert_allclose(rig.joint_weights.sum(axis=1), 1.0, atol=1e-6)
    assert np.all(np.diff(rig.joint_weights, axis=1) <= 0) and np.all(rig.joint_weights >= 0)
    w, _, _ = bases_fn(metres * SCALE)
    np.testing.assert_array_equal(rig.joint_indices[:, 0], np.argmax(w, axis=1))


def test_blendshape_offsets_equal_the_bases_in_metres(lod_points):
    metres, _ = lod_points
    model_points = metres * SCALE
    bases = evaluate_bases(bases_fn, model_points, SCALE, chunk=37)  # chunking must not matter
    rig = rig_lod(metres, bases, skeleton_from_joints(JOINTS))
    _, e, p = bases_fn(model_points)
    n = len(metres)
    for k in (0, 17, 49):
        np.testing.assert_allclose(rig_shape(rig, f"exp_{k:02d}").dense(n), e[:, :, k] / SCALE, atol=1e-8)
    for i in (0, 20, 35):
        np.testing.assert_allclose(rig_shape(rig, f"pose_{i:02d}").dense(n), p[:, i, :] / SCALE, atol=1e-8)
    # bind points carry the canonical pose's correctives so that θ = θ_c gives the canonical mesh
    np.testing.assert_allclose(
        rig.points, metres - np.einsum("vik,i->vk", p / SCALE, pose_feature(canonical_pose())), atol=1e-6
    )
    np.testing.assert_allclose(bind_points(metres, bases), rig.points, atol=1e-6)


def rig_shape(rig, name):
    return next(s for s in rig.blendshapes if s.name == name)


def test_skeleton_binds_the_canonical_pose_and_rests_in_flame_zero_pose():
    skel = skeleton_from_joints(JOINTS)
    np.testing.assert_allclose(skel.rest_transforms[:, :3, :3], np.broadcast_to(np.eye(3), (5, 3, 3)))
    np.testing.assert_allclose(skel.rest_transforms[2, :3, 3], JOINTS[2] - JOINTS[1])
    np.testing.assert_allclose(skel.bind_transforms[2, :3, 3], JOINTS[2])  # the jaw rotates about itself
    assert skel.bind_transforms[2, 1, 2] == pytest.approx(-np.sin(0.2))  # 0.2 rad about +x
    np.testing.assert_allclose(skel.bind_transforms[[0, 1, 3, 4], :3, :3], np.broadcast_to(np.eye(3), (4, 3, 3)))
    eye = np.broadcast_to(np.eye(4), (5, 4, 4))
    np.testing.assert_allclose(skinning_transforms(skel, canonical_pose()), eye, atol=1e-12)


def test_canonical_pose_reproduces_the_canonical_mesh(lod_points):
    metres, faces = lod_points
    bases = evaluate_bases(bases_fn, metres * SCALE, SCALE)
    skel = skeleton_from_joints(JOINTS)
    lod = _lod(rig_lod(metres, bases, skel, threshold=0.0), faces)
    np.testing.assert_allclose(skin_lod(lod, skel, canonical_pose()), metres, atol=1e-6)


def test_arkit_shapes_at_rest_equal_the_joint_driven_deformation(lod_points, rig_maps):
    metres, faces = lod_points
    bases = evaluate_bases(bases_fn, metres * SCALE, SCALE)
    skel = skeleton_from_joints(JOINTS)
    rig = rig_lod(metres, bases, skel, rig_maps, threshold=0.0)
    lod = _lod(rig, faces)
    rest = np.zeros((5, 3))
    for name in ("jawOpen", "mouthSmileLeft"):
        i = ARKIT_NAMES.index(name)
        theta = rig_maps.arkit_to_pose[i].reshape(5, 3)
        psi = rig_maps.arkit_to_expression[i]
        driven = skin_lod(lod, skel, theta, psi)
        shaped = skin_lod(lod, skel, rest, None, {name: 1.0})
        np.testing.assert_allclose(shaped, driven, atol=1e-6)
    jaw = skin_lod(lod, skel, rest, None, {"jawOpen": 1.0}) - skin_lod(lod, skel, rest)
    assert np.linalg.norm(jaw, axis=1).max() > 1e-3  # it does move the jaw
    # a pure-expression unit is the expression bases times ψ
    e = bases.expression
    smile = rig_shape(rig, "mouthSmileLeft").dense(len(metres))
    np.testing.assert_allclose(smile, 1.5 * e[:, :, 0], atol=1e-8)


def test_bad_bases_shapes_are_an_error(lod_points):
    metres, _ = lod_points
    with pytest.raises(ValueError, match="expected"):
        evaluate_bases(
            lambda p: (np.zeros((len(p), 5)), np.zeros((len(p), 50, 3)), np.zeros((len(p), 36, 3))), metres, 6
        )
