"""Sampling: the mixture over the trained codes, the Gaussian, determinism per seed, truncation, interpolation."""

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
    codes = sample_codes(stats, seed=1, count=4000, sampler="gaussian")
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
    full = sample_codes(stats, seed=3, count=500, truncation=1.0, sampler="gaussian")
    half = sample_codes(stats, seed=3, count=500, truncation=0.5, sampler="gaussian")
    zero = sample_codes(stats, seed=3, count=2, truncation=0.0, sampler="gaussian")
    for name in ("z_shape", "z_detail", "z_color"):
        spread_full = (getattr(full, name) - stats.mean[name]).std()
        spread_half = (getattr(half, name) - stats.mean[name]).std()
        assert torch.isclose(spread_half, 0.5 * spread_full, rtol=1e-4)
        assert torch.allclose(getattr(zero, name), stats.mean[name].expand(2, -1))
    with pytest.raises(UserError):
        sample_codes(stats, seed=3, count=1, truncation=-1.0)


def nearest_rows(table: torch.Tensor, drawn: torch.Tensor) -> list[int]:
    return torch.cdist(drawn, table).argmin(dim=1).tolist()


def test_a_mixture_crowd_covers_every_trained_code_before_repeating(model):
    stats = CodeStatistics.from_model(model)
    trained = {t: getattr(model, t).weight.detach() for t in ("z_shape", "z_detail", "z_color")}
    # t = 0 gives the anchors themselves: twice the six trained rows, each once per round
    exact = sample_codes(stats, seed=5, count=12, truncation=0.0)
    shape_rows = nearest_rows(trained["z_shape"], exact.z_shape)
    colour_rows = nearest_rows(trained["z_color"], exact.z_color)
    assert torch.equal(exact.z_shape, trained["z_shape"][shape_rows])
    assert sorted(shape_rows[:6]) == list(range(6)) and sorted(colour_rows[:6]) == list(range(6))
    assert shape_rows[6:] == shape_rows[:6]
    # detail follows its shape anchor; colour is picked on its own
    assert torch.equal(exact.z_detail, trained["z_detail"][shape_rows])
    assert colour_rows != shape_rows
    # the default t adds noise of t · h of each dimension's spread around the anchors
    crowd = sample_codes(stats, seed=5, count=12)
    noise = (crowd.z_shape - trained["z_shape"][shape_rows]) / stats.std["z_shape"]
    assert 0.2 < float(noise.std()) < 0.5  # 0.7 · 0.5
    assert not torch.allclose(crowd.z_shape[0], crowd.z_shape[6])
    # a different seed starts the order elsewhere
    other = nearest_rows(trained["z_shape"], sample_codes(stats, seed=6, count=6, truncation=0.0).z_shape)
    assert sorted(other) == list(range(6)) and other != shape_rows[:6]


def test_the_gaussian_sampler_collapses_a_crowd_where_the_mixture_does_not():
    """Codes of many scans in many dimensions: Gaussian draws are nearest to few rows."""
    gen = torch.Generator().manual_seed(0)
    rows = torch.randn(40, 64, generator=gen) * 2.0
    stats = CodeStatistics(
        mean={t: rows.mean(0) for t in ("z_shape", "z_detail", "z_color")},
        std={t: rows.std(0, correction=0) for t in ("z_shape", "z_detail", "z_color")},
        count=40,
        rows={t: rows for t in ("z_shape", "z_detail", "z_color")},
    )
    gaussian = set(nearest_rows(rows, sample_codes(stats, 0, 40, sampler="gaussian").z_shape))
    mixture = set(nearest_rows(rows, sample_codes(stats, 0, 40).z_shape))
    assert len(mixture) == 40 and len(gaussian) < 30
    without_rows = CodeStatistics(mean=stats.mean, std=stats.std, count=40)
    with pytest.raises(UserError, match="gaussian"):
        sample_codes(without_rows, 0, 1)
    with pytest.raises(UserError, match="sampler"):
        sample_codes(stats, 0, 1, sampler="uniform")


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
