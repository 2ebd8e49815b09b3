"""The numpy FLAME LBS that every exporter is checked against."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.geometry.skinning import (
    flame_blendshape_weights,
    joint_world_transforms,
    pose_feature,
    rodrigues,
    skin_lod,
    skinning_transforms,
)
from pipeline.testing.toy_asset import toy_asset


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    return toy_asset(tmp_path_factory.mktemp("tex"), lod_subdivisions=(2,))


def test_rodrigues_matches_scipy_and_is_a_rotation():
    rng = np.random.default_rng(1)
    r = rng.normal(0, 1.0, (20, 3))
    mats = rodrigues(r)
    np.testing.assert_allclose(mats, Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(mats @ np.transpose(mats, (0, 2, 1)), np.broadcast_to(np.eye(3), mats.shape), atol=1e-12)
    np.testing.assert_allclose(rodrigues(np.zeros(3)), np.eye(3))


def test_pose_feature_is_r_minus_i_of_the_four_non_root_joints():
    theta = np.zeros((5, 3))
    assert np.all(pose_feature(theta) == 0)
    theta[0] = [0.0, 1.0, 0.0]  # the root does not enter the feature
    assert np.all(pose_feature(theta) == 0)
    theta[2] = [0.3, 0.0, 0.0]  # jaw = joint 2 → entries 9..17
    feat = pose_feature(theta)
    np.testing.assert_allclose(
        feat[9:18], (Rotation.from_rotvec([0.3, 0, 0]).as_matrix() - np.eye(3)).ravel(), atol=1e-12
    )
    assert np.all(feat[:9] == 0) and np.all(feat[18:] == 0)
    weights = flame_blendshape_weights(theta, np.array([0.5, -1.0]))
    assert weights["exp_00"] == 0.5 and weights["exp_01"] == -1.0
    assert weights["pose_13"] == pytest.approx(feat[13])


def test_zero_pose_and_expression_leave_the_bind_mesh_unchanged(asset):
    lod = asset.lods[0]
    np.testing.assert_allclose(skin_lod(lod, asset.skeleton), lod.points, atol=1e-7)
    np.testing.assert_allclose(
        skinning_transforms(asset.skeleton, np.zeros(15)), np.tile(np.eye(4), (5, 1, 1)), atol=1e-12
    )
    world = joint_world_transforms(asset.skeleton, np.zeros(15))
    np.testing.assert_allclose(world, asset.skeleton.bind_transforms, atol=1e-12)


def test_root_rotation_moves_the_head_rigidly_about_the_root_joint(asset):
    lod = asset.lods[0]
    theta = np.zeros((5, 3))
    theta[0] = [0.0, 0.7, 0.0]
    posed = skin_lod(lod, asset.skeleton, theta)
    root = asset.skeleton.bind_transforms[0, :3, 3]
    expected = (lod.points - root) @ Rotation.from_rotvec(theta[0]).as_matrix().T + root
    # the root rotation also rotates every child joint, so the whole head turns as one piece
    # except for the pose correctives, which are zero here because only the root moved
    np.testing.assert_allclose(posed, expected, atol=1e-6)


def test_jaw_rotation_opens_the_mouth_and_keeps_the_skull_still(asset):
    lod = asset.lods[0]
    theta = np.zeros((5, 3))
    theta[2] = [0.3, 0.0, 0.0]
    posed = skin_lod(lod, asset.skeleton, theta)
    jaw_weight = np.where(lod.joint_indices == 2, lod.joint_weights, 0.0).sum(axis=1)
    jaw = asset.skeleton.bind_transforms[2, :3, 3]
    rot = Rotation.from_rotvec(theta[2]).as_matrix()
    # LBS with only the jaw rotated: p' = p + w_jaw · (R − I)(p − j); the toy has no jaw correctives
    expected = lod.points + jaw_weight[:, None] * ((lod.points - jaw) @ (rot - np.eye(3)).T)
    np.testing.assert_allclose(posed, expected, atol=1e-6)
    np.testing.assert_allclose(posed[jaw_weight == 0], lod.points[jaw_weight == 0], atol=1e-9)
    # +x rotation swings the chin (in front of and below the jaw joint) down
    chin = (jaw_weight > 0.3) & (lod.points[:, 2] > jaw[2])
    assert chin.sum() >= 3
    assert np.all(posed[chin, 1] < lod.points[chin, 1])


def test_expression_weight_adds_exactly_its_offsets(asset):
    lod = asset.lods[0]
    psi = np.zeros(50)
    psi[1] = -1.7
    shape = lod.blendshape("exp_01")
    got = skin_lod(lod, asset.skeleton, None, psi)
    expected = lod.points.astype(np.float64).copy()
    expected[shape.point_indices] += -1.7 * shape.offsets
    np.testing.assert_allclose(got, expected, atol=1e-7)


def test_bad_pose_shape_is_rejected():
    with pytest.raises(ValueError, match="shape"):
        pose_feature(np.zeros(14))
