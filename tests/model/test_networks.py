"""GANHead's networks: sizes against the reference, output ranges, init, codes, determinism."""

from __future__ import annotations

import dataclasses
import math
import os

import pytest
import torch

from pipeline.errors import UserError
from pipeline.model.ganhead import GANHead
from pipeline.model.generator import adain, sample_volume
from pipeline.model.networks import ImplicitMLP, positional_encoding
from pipeline.model.presets import PAPER, PRESETS, SMALL, THETA_COND_DIM, MLPSpec, get_preset
from pipeline.testing.tiny_head import tiny_head_model


@pytest.fixture
def device() -> torch.device:
    return torch.device(os.environ.get("GANHEAD_TEST_DEVICE", "cpu"))


@pytest.fixture(scope="module")
def head():
    return tiny_head_model()


@pytest.fixture(scope="module")
def paper(head) -> GANHead:
    return GANHead.from_preset("paper", 3, head_model=head)


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def _weight_normed(sizes: list[tuple[int, int]]) -> int:
    """Parameters of weight-normed linear layers: v (out·in), g (out), bias (out)."""
    return sum(i * o + 2 * o for i, o in sizes)


def test_paper_layer_sizes_follow_the_reference(paper):
    """docs/model.md §2.3-2.7 layer tables, with T's latent fixed to n_c + 65 = 321 (so 39 + 321 + 485 = 845)."""
    assert paper.occupancy_net.mlp.layer_sizes == [(91, 256), (256, 256), (256, 256), (256, 229), (256, 1)]
    assert paper.normal_net.mlp.layer_sizes == [
        (396, 256), (256, 256), (256, 256), (256, 217), (256, 256), (256, 256), (256, 256), (256, 256), (256, 3),
    ]  # fmt: skip
    assert paper.color_net.mlp.layer_sizes[0] == (39 + 256 + 65 + 229 + 256, 256)
    assert paper.color_net.mlp.layer_sizes[1:] == paper.normal_net.mlp.layer_sizes[1:]
    assert paper.bases_net.mlp.layer_sizes == [(3, 128), (128, 128), (128, 128), (128, 128), (128, 5)]
    assert tuple(paper.bases_net.head.weight.shape) == (258, 128)
    assert paper.deshape_net.mlp.layer_sizes == [(103, 128), (128, 128), (128, 128), (128, 128), (128, 3)]
    assert PAPER.feature_dim == 229 and PAPER.normal_feature_dim == 256
    assert (PAPER.dim_shape, PAPER.dim_detail, PAPER.dim_color) == (256, 128, 256)
    assert paper.occupancy_net.mlp.spec.pe_dim == 27 and paper.normal_net.mlp.spec.pe_dim == 39


def test_paper_parameter_counts(paper):
    g = paper.generator
    assert tuple(g.const.shape) == (1, 256, 2, 8, 8)
    expected_generator = (
        256 * 2 * 8 * 8  # learned constant
        + (256 * 512 + 512)  # AdaIN style of the constant
        + (256 * 128 * 27 + 128) + (256 * 256 + 256)  # block 0 conv + style
        + (128 * 64 * 27 + 64) + (256 * 128 + 128)  # block 1 conv + style
        + (64 * 64 * 27 + 64)  # block 2 conv, no AdaIN
    )  # fmt: skip
    assert _count(g) == expected_generator == 1_479_808
    assert _count(paper.occupancy_net) == _weight_normed(paper.occupancy_net.mlp.layer_sizes) == 215_244
    assert _count(paper.normal_net) == _weight_normed(paper.normal_net.mlp.layer_sizes)
    assert _count(paper.color_net) == _weight_normed(paper.color_net.mlp.layer_sizes)
    bases_mlp = _weight_normed([(3, 128), (128, 128), (128, 128), (128, 128), (128, 5)])
    assert _count(paper.bases_net) == bases_mlp + 128 * 258 + 258  # head: no weight norm
    assert _count(paper.deshape_net) == _weight_normed(paper.deshape_net.mlp.layer_sizes)
    codes = 3 * (256 + 128 + 256)
    parts = (g, paper.occupancy_net, paper.normal_net, paper.color_net, paper.deformer)
    assert _count(paper) == sum(_count(p) for p in parts) + codes


def test_state_dict_holds_learned_weights_only(paper):
    keys = list(paper.state_dict())
    assert not any(k.startswith("deformer.flame.") for k in keys)
    assert {"z_shape.weight", "z_detail.weight", "z_color.weight"} <= set(keys)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_output_shapes_and_ranges(name, head, device):
    model = GANHead.from_preset(name, 2, head_model=head).to(device)
    preset = model.preset
    codes = model.codes(torch.tensor([0, 1], device=device))
    assert codes.z_shape.shape == (2, preset.dim_shape) and torch.count_nonzero(codes.z_shape) == 0
    volume = model.feature_volume(codes.z_shape)
    assert volume.shape == (2, preset.generator.out_channels, *preset.generator.volume_size)
    if name == "paper":
        assert volume.shape == (2, 64, 16, 64, 64)
    x = torch.rand(2, 40, 3, device=device) * 2 - 1
    occ = model.occupancy(x, volume)
    assert occ.logit.shape == (2, 40) and occ.feature.shape == (2, 40, preset.feature_dim)
    nrm = model.normal(x, codes.z_detail, occ.feature)
    assert nrm.normal.shape == (2, 40, 3) and nrm.feature.shape == (2, 40, preset.normal_feature_dim)
    assert torch.allclose(nrm.normal.norm(dim=-1), torch.ones(2, 40, device=device), atol=1e-5)
    subject = model.subject(torch.randn(2, 100, device=device))
    assert subject.thetas.shape == (2, THETA_COND_DIM)
    rgb = model.color(x, codes.z_color, subject.thetas, occ.feature, nrm.feature)
    assert rgb.shape == (2, 40, 3) and torch.isfinite(rgb).all()
    bases = model.bases(x, subject.betas)
    assert bases.weights.shape == (2, 40, 5)
    assert (bases.weights >= 0).all()
    assert torch.allclose(bases.weights.sum(dim=-1), torch.ones(2, 40, device=device), atol=1e-5)
    assert bases.pose_dirs.shape == (2, 40, 36, 3) and bases.expr_dirs.shape == (2, 40, 3, 50)
    assert torch.count_nonzero(bases.pose_dirs) == 0 and torch.count_nonzero(bases.expr_dirs) == 0  # zero-init head


def test_lbs_weights_are_a_sharp_softmax(head):
    model = GANHead.from_preset("small", 1, head_model=head)
    x = torch.rand(1, 30, 3) * 2 - 1
    logits = model.bases_net.mlp(x).out
    assert torch.allclose(model.bases_net(x).weights, torch.softmax(20.0 * logits, dim=-1))


def test_color_latent_is_color_code_plus_65_for_any_size(head):
    """Upstream hard-codes 129 (only right for n_c = 64); here T's latent follows n_c."""
    for dim_color in (64, 256, 48):
        preset = dataclasses.replace(SMALL, dim_color=dim_color)
        assert preset.color_latent_dim == dim_color + 65
        model = GANHead(preset, 1, head)
        pe, first_in = preset.color.pe_dim, model.color_net.mlp.layer_sizes[0][0]
        assert model.color_net.mlp.cond_dims[:2] == (dim_color, THETA_COND_DIM)
        assert first_in == pe + dim_color + THETA_COND_DIM + preset.feature_dim + preset.normal_feature_dim
        x = torch.zeros(1, 5, 3)
        occ = model.occupancy(x, model.feature_volume(torch.zeros(1, preset.dim_shape)))
        nrm = model.normal(x, torch.zeros(1, preset.dim_detail), occ.feature)
        rgb = model.color(x, torch.zeros(1, dim_color), torch.zeros(1, 65), occ.feature, nrm.feature)
        assert rgb.shape == (1, 5, 3)


def test_color_depends_on_pose_and_expression(head):
    model = GANHead.from_preset("small", 1, head_model=head)
    x = torch.rand(1, 10, 3) * 2 - 1
    occ = model.occupancy(x, model.feature_volume(torch.zeros(1, 64)))
    nrm = model.normal(x, torch.zeros(1, 32), occ.feature)
    thetas = torch.zeros(1, 65)
    base = model.color(x, torch.zeros(1, 32), thetas, occ.feature, nrm.feature)
    for index in (6, 15 + 10):  # jaw x, one expression coefficient
        moved = thetas.clone()
        moved[0, index] = 0.5
        assert not torch.allclose(model.color(x, torch.zeros(1, 32), moved, occ.feature, nrm.feature), base)


@pytest.mark.parametrize("name", sorted(n for n, p in PRESETS.items() if not p.template_prior))
def test_geometric_init_is_positive_inside(name, head):
    """G starts as an occupancy blob: positive at the origin, falling with radius, negative far out."""
    model = GANHead.from_preset(name, 1, head_model=head)
    volume = model.feature_volume(torch.zeros(1, model.preset.dim_shape))
    directions = torch.nn.functional.normalize(
        torch.randn(1, 500, 3, generator=torch.Generator().manual_seed(0)), dim=-1
    )
    means = [model.occupancy(r * directions, volume).logit.mean().item() for r in (0.0, 0.5, 1.0, 2.0, 3.0)]
    assert means[0] > 0.5
    assert all(a > b for a, b in zip(means, means[1:], strict=False))
    assert means[-1] < 0.0


def test_skip_connection_and_feature_tap():
    spec = MLPSpec(width=16, depth=4, multires=2, skip_in=(2,), activation="relu", feature_layer=1)
    mlp = ImplicitMLP(spec, 2, cond_dims=(4,))
    assert mlp.layer_sizes == [(15 + 4, 16), (16, 1), (16, 16), (16, 16), (16, 2)]
    x, cond = torch.randn(7, 3), torch.randn(7, 4)
    out = mlp(x, (cond,))
    pe = positional_encoding(x, 2)
    h0 = torch.relu(mlp.layers[0](torch.cat([pe, cond], dim=-1)))
    h1 = torch.relu(mlp.layers[1](h0))
    h2 = torch.relu(mlp.layers[2](torch.cat([h1, pe], dim=-1) / math.sqrt(2.0)))
    h3 = torch.relu(mlp.layers[3](h2))
    assert torch.allclose(out.out, mlp.layers[4](h3), atol=1e-6)
    assert torch.allclose(out.feature, h1, atol=1e-6)
    broadcast = mlp(x[None], (cond[:1][None],)).out  # a (B, 1, c) condition broadcasts over points
    assert torch.allclose(broadcast[0], mlp(x, (cond[:1].expand(7, 4),)).out, atol=1e-6)


def test_positional_encoding_width_and_values():
    x = torch.tensor([[0.5, -1.0, 2.0]])
    pe = positional_encoding(x, 4)
    assert pe.shape == (1, 27) and positional_encoding(x, 6).shape == (1, 39)
    assert torch.allclose(pe[0, :3], x[0])
    assert torch.allclose(pe[0, 3:6], torch.sin(x[0])) and torch.allclose(pe[0, 24:27], torch.cos(8 * x[0]))


def test_adain_sets_channel_statistics():
    x = torch.randn(2, 3, 4, 5, 6)
    style = torch.tensor([[1.0, -2.0, 0.5, 2.0, 0.1, 3.0], [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]])
    out = adain(x, style)
    assert torch.allclose(out.mean(dim=(2, 3, 4)), style[:, :3], atol=1e-5)
    assert torch.allclose(out.std(dim=(2, 3, 4)), style[:, 3:], atol=1e-3)


def test_volume_lookup_axes_and_style_modulation(head):
    volume = torch.arange(2 * 3 * 4 * 5, dtype=torch.float32).reshape(1, 2, 3, 4, 5)  # (B, C, D, H, W)
    corners = torch.tensor([[[-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]]])
    got = sample_volume(volume, corners)[0]
    expected = torch.stack([volume[0, :, 0, 0, 0], volume[0, :, 0, 0, 4], volume[0, :, 0, 3, 0], volume[0, :, 2, 0, 0]])
    assert torch.equal(got, expected)  # x → W, y → H, z → D
    assert torch.equal(sample_volume(volume, torch.full((1, 1, 3), 1.5))[0, 0], torch.zeros(2))
    model = GANHead.from_preset("small", 1, head_model=head)
    a = model.feature_volume(torch.zeros(1, 64))
    b = model.feature_volume(torch.randn(1, 64, generator=torch.Generator().manual_seed(1)))
    assert not torch.allclose(a, b)


def test_sampled_color_code_is_independent_of_detail_code(head):
    """Upstream reused the scaled z_detail for z_color (docs/model.md §5.5); each table must get its own draw."""
    preset = dataclasses.replace(SMALL, dim_detail=32, dim_color=48)  # unequal sizes must work
    model = GANHead(preset, 10, head)
    with torch.no_grad():
        gen = torch.Generator().manual_seed(0)
        for table in (model.z_shape, model.z_detail, model.z_color):
            table.weight.copy_(torch.randn(table.weight.shape, generator=gen))
    codes = model.sample_codes(4000, torch.Generator().manual_seed(1), std_scale=0.7)
    assert codes.z_detail.shape == (4000, 32) and codes.z_color.shape == (4000, 48)
    detail = (codes.z_detail - codes.z_detail.mean(0)) / codes.z_detail.std(0)
    color = (codes.z_color[:, :32] - codes.z_color[:, :32].mean(0)) / codes.z_color[:, :32].std(0)
    correlation = (detail * color).mean(dim=0)  # per-dimension correlation
    assert correlation.abs().max().item() < 0.1
    weight = model.z_color.weight
    assert torch.allclose(codes.z_color.mean(0), weight.mean(0), atol=0.1)
    assert torch.allclose(codes.z_color.std(0), 0.7 * weight.std(0, correction=0), rtol=0.1)
    again = model.sample_codes(4000, torch.Generator().manual_seed(1), std_scale=0.7)
    assert torch.equal(again.z_color, codes.z_color)


def test_construction_is_deterministic_for_a_seed(head):
    state = torch.random.get_rng_state()
    a = GANHead.from_preset("small", 2, head_model=head, seed=5).state_dict()
    b = GANHead.from_preset("small", 2, head_model=head, seed=5).state_dict()
    c = GANHead.from_preset("small", 2, head_model=head, seed=6).state_dict()
    assert torch.equal(torch.random.get_rng_state(), state)  # the global RNG is untouched
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a)


def test_unknown_preset_is_a_user_error():
    with pytest.raises(UserError, match="huge"):
        get_preset("huge")


def test_deformed_occupancy_in_the_canonical_pose(head, device):
    """In the canonical pose the correspondence is the point itself, and G gets gradients."""
    model = GANHead.from_preset("small", 1, head_model=head).to(device)
    subject = model.subject(torch.zeros(1, 100, device=device))
    x_d = (torch.rand(1, 20, 3, device=device) * 2 - 1) * 0.4
    volume = model.feature_volume(model.codes(torch.tensor([0], device=device)).z_shape)
    out = model.deformed_occupancy(x_d, subject, volume, implicit_grad=True)
    assert out.valid.all()
    assert (out.x_c - x_d).abs().max().item() < 1e-4
    direct = model.canonical_occupancy(x_d, subject.betas, volume)
    assert torch.allclose(out.logit, direct.logit, atol=1e-4)
    out.logit.sum().backward()
    assert model.occupancy_net.mlp.layers[0].v.grad.abs().sum() > 0
    assert model.deshape_net.mlp.layers[0].v.grad.abs().sum() > 0


def test_generator_convolution_with_gradients_equals_the_plain_one():
    """With gradients on, a small volume is convolved with D and W swapped (oneDNN): same values and gradients."""
    from pipeline.model.generator import ONEDNN_MIN_ROWS, _conv3d

    torch.manual_seed(0)
    conv = torch.nn.Conv3d(32, 16, kernel_size=3, padding=1)
    h = torch.randn(1, 32, 16, 32, 32, requires_grad=True)
    assert 32 * 16 * 32 <= ONEDNN_MIN_ROWS < 32 * 32 * 32  # the shape the swap is for
    weights = torch.randn(1, 16, 16, 32, 32)
    fast = _conv3d(conv, h)
    (fast * weights).sum().backward()
    grad_fast, grad_w_fast = h.grad.clone(), conv.weight.grad.clone()
    h.grad, conv.weight.grad = None, None
    plain = conv(h)
    (plain * weights).sum().backward()
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(h.grad, grad_fast, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(conv.weight.grad, grad_w_fast, rtol=1e-4, atol=1e-2)
    with torch.no_grad():
        assert torch.equal(_conv3d(conv, h), conv(h))  # inference keeps the plain call, bit for bit
