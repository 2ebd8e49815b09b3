"""The torch FLAME layer against an independent numpy LBS written here."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.model.flame import FlameLayer, batch_rodrigues, canonical_pose
from pipeline.testing.tiny_head import tiny_head_model


def _rodrigues_np(r: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(r)
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def _numpy_lbs(model, betas, expression, pose):
    """FLAME written out longhand: per-joint world transforms, per-vertex blend."""
    coeffs_id = np.zeros(300)
    coeffs_id[: len(betas)] = betas
    coeffs_ex = np.zeros(100)
    coeffs_ex[: len(expression)] = expression
    coeffs = np.concatenate([coeffs_id, coeffs_ex])
    shaped = model.v_template.astype(np.float64) + model.shapedirs.astype(np.float64) @ coeffs
    joints = model.j_regressor.astype(np.float64) @ shaped
    rots = [_rodrigues_np(pose[3 * j : 3 * j + 3]) for j in range(5)]
    feature = np.concatenate([(rots[j] - np.eye(3)).ravel() for j in range(1, 5)])
    posed = shaped + model.posedirs.astype(np.float64) @ feature
    world = []
    for j in range(5):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        parent = int(model.parents[j])
        local[:3, 3] = joints[j] - (joints[parent] if parent >= 0 else 0)
        world.append(local if parent < 0 else world[parent] @ local)
    skin = []
    for j in range(5):
        unbind = np.eye(4)
        unbind[:3, 3] = -joints[j]
        skin.append(world[j] @ unbind)
    out = np.zeros_like(posed)
    homo = np.concatenate([posed, np.ones((len(posed), 1))], axis=1)
    for j in range(5):
        out += model.weights[:, j : j + 1] * (homo @ skin[j].T)[:, :3]
    return out


@pytest.fixture(scope="module")
def model():
    return tiny_head_model(subdivisions=2)


def test_torch_lbs_matches_independent_numpy_lbs(model):
    layer = FlameLayer(model).double()
    rng = np.random.default_rng(3)
    for _ in range(4):
        betas, expression = rng.normal(0, 1, 100), rng.normal(0, 1, 50)
        pose = rng.normal(0, 0.3, 15)
        out = layer(torch.from_numpy(betas)[None], torch.from_numpy(expression)[None], torch.from_numpy(pose)[None])
        expected = _numpy_lbs(model, betas, expression, pose)
        assert np.abs(out.vertices[0].numpy() - expected).max() < 1e-5


def test_batched_equals_one_by_one(model):
    layer = FlameLayer(model)
    gen = torch.Generator().manual_seed(0)
    betas, pose = torch.randn(3, 100, generator=gen), torch.randn(3, 15, generator=gen) * 0.2
    batched = layer(betas, None, pose).vertices
    for i in range(3):
        single = layer(betas[i : i + 1], None, pose[i : i + 1]).vertices[0]
        assert torch.allclose(batched[i], single, atol=1e-6)


def test_zero_parameters_return_the_template(model):
    out = FlameLayer(model)()
    assert np.allclose(out.vertices[0].numpy(), model.v_template, atol=1e-7)
    assert torch.count_nonzero(out.pose_feature) == 0


def test_jaw_rotation_moves_only_jaw_weighted_vertices(model):
    layer = FlameLayer(model)
    pose = torch.zeros(1, 15)
    pose[0, 6] = 0.3
    moved = np.linalg.norm(layer(pose=pose).vertices[0].numpy() - model.v_template, axis=1)
    jaw = model.weights[:, 2] > 0
    assert moved[jaw].max() > 1e-3  # the mouth region moves by millimetres
    assert moved[~jaw].max() < 1e-7


def test_rodrigues_is_a_rotation_and_gradients_flow(model):
    r = torch.randn(16, 3, dtype=torch.float64, requires_grad=True)
    mats = batch_rodrigues(r)
    eye = torch.eye(3, dtype=torch.float64).expand(16, 3, 3)
    assert torch.allclose(mats @ mats.transpose(1, 2), eye, atol=1e-6)
    layer = FlameLayer(model)
    betas = torch.zeros(1, 100, requires_grad=True)
    layer(betas, pose=canonical_pose()).vertices.sum().backward()
    assert betas.grad is not None and torch.isfinite(betas.grad).all() and betas.grad.abs().sum() > 0


def test_canonical_pose_opens_the_jaw_by_0_2_rad():
    pose = canonical_pose(2)
    assert pose.shape == (2, 15) and float(pose[0, 6]) == pytest.approx(0.2)
    assert torch.count_nonzero(pose) == 2
