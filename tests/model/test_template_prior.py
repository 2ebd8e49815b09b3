"""The anchored preset's template prior, face atlas and UV colour path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.model.ganhead import GANHead
from pipeline.model.head_model import load_head_model
from pipeline.model.template_prior import PRIOR_CLAMP, face_atlas
from pipeline.training.uv_texture import fit_texture_pca


@pytest.fixture(scope="module")
def head():
    return load_head_model()


@pytest.fixture(scope="module")
def anchored():
    model = GANHead.from_preset("anchored", 2)
    model.template_prior.build_()
    return model


def test_prior_is_zero_on_the_template_and_saturates_away_from_it(anchored):
    prior = anchored.template_prior
    surface = prior.surface
    on = torch.from_numpy(surface.vertices[surface.faces[:, 0]]).float()
    logit_on = prior.logit(on)
    assert float(logit_on.abs().median()) < 0.5  # within half a millimetre of the surface
    centre = torch.from_numpy(surface.eye_centres.mean(axis=0) - [0.0, 0.0, 0.3]).float()[None]  # inside the skull
    assert float(prior.logit(centre)) == pytest.approx(PRIOR_CLAMP, abs=1e-2)
    far = torch.tensor([[5.0, 5.0, 5.0]])
    assert float(prior.logit(far)) == pytest.approx(-PRIOR_CLAMP, abs=1e-2)


def test_prior_gradient_points_inward(anchored):
    """d logit / dx is along −normal near the surface: Broyden's implicit gradients see the template."""
    prior = anchored.template_prior
    surface = prior.surface
    tip = surface.vertices[np.argmax(surface.vertices[:, 2])]  # nose tip, face towards +Z
    x = torch.tensor(tip[None] + [0.0, 0.0, 0.001], dtype=torch.float32, requires_grad=True)
    prior.logit(x).sum().backward()
    grad = x.grad[0].numpy()
    assert grad[2] < 0 and abs(grad[2]) > 5 * max(abs(grad[0]), abs(grad[1]))


def test_anchored_model_starts_as_the_template(anchored):
    """The residual's last layer is zero: G's logit is the prior's at initialisation."""
    x = torch.randn(1, 300, 3, generator=torch.Generator().manual_seed(1))
    volume = anchored.feature_volume(torch.zeros(1, anchored.preset.dim_shape))
    assert torch.allclose(anchored.occupancy(x, volume).logit, anchored.template_prior.logit(x), atol=1e-6)


def test_face_atlas_charts_only_the_face_and_eyes_and_is_deterministic(head):
    atlas = face_atlas(head, 128)
    charted = atlas.uv_faces[:, 0] >= 0
    region = head.face_mask.astype(bool) | (head.part_ids > 0)
    assert np.array_equal(charted, region[head.faces].all(axis=1))
    assert 0.2 < charted.mean() < 0.9
    assert atlas.uvs.min() >= 0.0 and atlas.uvs.max() <= 1.0
    assert face_atlas(head, 128).digest == atlas.digest


def test_texture_pca_recovers_a_low_rank_set_and_whitens_its_codes():
    rng = np.random.default_rng(0)
    r, n = 8, 12
    mean = rng.uniform(0.2, 0.8, (r, r, 3))
    comps = rng.normal(0, 0.05, (2, r, r, 3))
    codes = rng.normal(0, 1, (n, 2))
    textures = mean[None] + np.einsum("nk,kijc->nijc", codes, comps)
    valid = np.ones((n, r, r), bool)
    valid[:, 0, 0] = False  # never seen: coverage 0
    valid[: n // 2, 1, 1] = False
    fit = fit_texture_pca(textures, valid, 4)
    rebuilt = fit["mean"][None] + np.einsum("nk,kijc->nijc", fit["coefficients"], fit["basis"])
    seen = valid[..., None].repeat(3, axis=-1)
    seen[:, 1, 1] = False  # filled with the mean for half the scans: not exactly recoverable there
    assert np.abs(rebuilt - textures)[seen].max() < 1e-4
    assert fit["coverage"][0, 0] == 0.0 and fit["coverage"][1, 1] == pytest.approx(0.5)
    assert fit["explained"][:2].sum() > 0.99 and fit["explained"][2:].sum() < 0.01
    std = fit["coefficients"][:, :2].std(axis=0)
    assert np.allclose(std, 1.0, atol=1e-4)


def test_uv_path_paints_the_texture_near_the_template(anchored):
    """Next to the template's face the colour is the texture model's; far from it, T's."""
    prior = anchored.template_prior
    with torch.no_grad():
        prior.uv_mean.fill_(1.0)  # white face texture
        prior.uv_coverage.fill_(1.0)
    surface = prior.surface
    tip = surface.vertices[np.argmax(surface.vertices[:, 2])]
    pts = torch.tensor(np.stack([tip, tip + [0.0, 0.0, 1.0]]), dtype=torch.float32)[None]
    k = anchored.preset.uv_components
    z = torch.zeros(1, anchored.preset.dim_color)
    thetas = torch.zeros(1, 65)
    fs = torch.zeros(1, 2, anchored.preset.feature_dim)
    fn = torch.zeros(1, 2, anchored.preset.normal_feature_dim)
    rgb_t = anchored.color_net(pts, z[:, None], thetas[:, None], fs, fn)
    rgb = anchored.color(pts, z, thetas, fs, fn)
    assert k > 0
    part = torch.softmax(anchored.part_logits(fs), dim=-1)[0, 0, :3].sum()
    expected = part * 1.0 + (1 - part) * rgb_t[0, 0]
    assert torch.allclose(rgb[0, 0], expected, atol=1e-4)
    assert torch.allclose(rgb[0, 1], rgb_t[0, 1], atol=1e-5)
    with torch.no_grad():
        prior.uv_mean.fill_(0.5)
        prior.uv_coverage.zero_()


def test_a_checkpoint_keeps_its_own_atlas_whatever_xatlas_charts_here(anchored):
    """The texture model lives in the saved atlas: loading takes its size even if xatlas differs."""
    state = anchored.state_dict()
    state["template_prior.atlas_uvs"] = torch.rand(7, 2)
    fresh = GANHead.from_preset("anchored", 2)
    fresh.load_state_dict(state, strict=True)
    assert torch.equal(fresh.template_prior.atlas_uvs, state["template_prior.atlas_uvs"])
