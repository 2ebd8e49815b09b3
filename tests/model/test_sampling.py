"""Sampling: per-dimension Gaussian codes, deterministic per seed, truncation, interpolation, quick mesh."""

from __future__ import annotations

import pytest
import torch

from pipeline.errors import UserError
from pipeline.model.extract_quick import extract_quick
from pipeline.model.ganhead import GANHead
from pipeline.model.sampling import (
    CodeStatistics,
    interpolate_codes,
    resolve_code,
    sample_codes,
    select,
)
from pipeline.testing.tiny_head import tiny_head_model
from pipeline.training.toy_cache import tiny_preset


@pytest.fixture(autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def model() -> GANHead:
    """A tiny model whose code tables look trained: per-dimension means and spreads differ."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = GANHead(tiny_preset(), 6, tiny_head_model())
        with torch.no_grad():
            for table in (net.z_shape, net.z_detail, net.z_color):
                dim = table.weight.shape[1]
                table.weight.copy_(torch.randn(6, dim) * torch.linspace(0.2, 1.0, dim) + torch.linspace(-1, 1, dim))
    return net.eval()


def test_codes_follow_the_per_dimension_statistics(model):
    stats = CodeStatistics.from_model(model)
    assert torch.allclose(stats.mean["z_color"], model.z_color.weight.mean(dim=0))
    codes = sample_codes(stats, seed=1, count=4000)
    for name in ("z_shape", "z_detail", "z_color"):
        drawn = getattr(codes, name)
        assert torch.allclose(drawn.mean(dim=0), stats.mean[name], atol=0.08)
        assert torch.allclose(drawn.std(dim=0), stats.std[name], rtol=0.1)
    # each table draws its own noise: colour is not a function of detail (the upstream bug)
    eps_d = (codes.z_detail - stats.mean["z_detail"]) / stats.std["z_detail"]
    eps_c = (codes.z_color - stats.mean["z_color"]) / stats.std["z_color"]
    assert abs(float(torch.corrcoef(torch.stack([eps_d[:, 0], eps_c[:, 0]]))[0, 1])) < 0.1


def test_samples_are_deterministic_for_a_seed_and_differ_between_seeds(model):
    stats = CodeStatistics.from_model(model)
    a, b = sample_codes(stats, seed=7, count=3), sample_codes(stats, seed=7, count=3)
    assert torch.equal(a.z_shape, b.z_shape) and torch.equal(a.z_color, b.z_color)
    # avatar i of a seed does not depend on how many are drawn
    assert torch.equal(sample_codes(stats, seed=7, count=1, start=2).z_detail, a.z_detail[2:3])
    c = sample_codes(stats, seed=8, count=3)
    assert not torch.allclose(a.z_shape, c.z_shape)
    assert not torch.allclose(a.z_shape[0], a.z_shape[1])


def test_truncation_shrinks_the_spread(model):
    stats = CodeStatistics.from_model(model)
    full = sample_codes(stats, seed=3, count=500, truncation=1.0)
    half = sample_codes(stats, seed=3, count=500, truncation=0.5)
    zero = sample_codes(stats, seed=3, count=2, truncation=0.0)
    for name in ("z_shape", "z_detail", "z_color"):
        spread_full = (getattr(full, name) - stats.mean[name]).std()
        spread_half = (getattr(half, name) - stats.mean[name]).std()
        assert torch.isclose(spread_half, 0.5 * spread_full, rtol=1e-4)
        assert torch.allclose(getattr(zero, name), stats.mean[name].expand(2, -1))
    with pytest.raises(UserError):
        sample_codes(stats, seed=3, count=1, truncation=-1.0)


def test_interpolation_runs_between_the_named_codes(model):
    stats = CodeStatistics.from_model(model)
    ids = [f"scan{i}" for i in range(6)]
    a = resolve_code("scan1", model, stats, ids)
    b = resolve_code("seed:4", model, stats, ids)
    assert torch.equal(a.z_shape[0], model.z_shape.weight[1])
    assert torch.equal(resolve_code("#1", model, stats, ids).z_color, a.z_color)
    line = interpolate_codes(a, b, 5)
    assert line.z_shape.shape == (5, model.preset.dim_shape)
    assert torch.allclose(line.z_shape[0], a.z_shape[0]) and torch.allclose(line.z_color[-1], b.z_color[0])
    assert torch.allclose(line.z_detail[2], 0.5 * (a.z_detail[0] + b.z_detail[0]))
    with pytest.raises(UserError, match="not a training scan id"):
        resolve_code("nobody", model, stats, ids)
    with pytest.raises(UserError):
        interpolate_codes(a, b, 1)


def test_quick_mesh_is_deterministic_and_coloured(model):
    stats = CodeStatistics.from_model(model)
    codes = sample_codes(stats, seed=0, count=2)
    m1 = extract_quick(model, select(codes, 0), resolution=24)
    m2 = extract_quick(model, select(codes, 0), resolution=24)
    assert len(m1.faces) > 100 and m1.colors.shape == (len(m1.vertices), 3) and m1.colors.dtype.name == "uint8"
    assert (m1.vertices == m2.vertices).all() and (m1.colors == m2.colors).all()
    assert abs(m1.vertices).max() <= 1.0 + 1e-6
    other = extract_quick(model, select(codes, 1), resolution=24)
    assert len(other.vertices) != len(m1.vertices) or not (other.colors == m1.colors).all()
    # with β the mesh is queried through D (canonical-with-β space)
    shaped = extract_quick(model, select(codes, 0), betas=torch.ones(1, 100), resolution=24)
    assert len(shaped.faces) > 100
