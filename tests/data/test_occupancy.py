"""Winding-number inside labels against analytic shapes, and the inside-decidability check."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.data.occupancy import WindingNumber, check_inside, inside_labels, sample_surface


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces, np.int64)


def _queries(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    uniform = rng.uniform(-0.12, 0.12, (n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    near = direction * (0.1 + rng.normal(0, 0.005, (n, 1)))
    return np.concatenate([uniform, near])


def test_labels_match_analytic_sphere_away_from_surface(sphere):
    v, f = sphere
    q = _queries(3000, 0)
    r = np.linalg.norm(q, axis=1)
    away = np.abs(r - 0.1) > 0.001  # the facets deviate from the sphere by < 0.0004
    labels = inside_labels(v, f, q)
    agreement = np.mean(labels[away] == (r[away] < 0.1))
    assert agreement > 0.995
    assert away.sum() > 4000


def test_labels_do_not_depend_on_chunk_size_and_survive_holes_and_overlaps(sphere):
    v, f = sphere
    q = _queries(1500, 1)
    wn = WindingNumber(v, f)
    np.testing.assert_array_equal(wn(q, chunk_size=97), wn(q))
    r = np.linalg.norm(q, axis=1)
    clear = np.abs(r - 0.1) > 0.01
    # a small hole (top cap removed): labels away from the hole do not change
    keep = v[f].mean(axis=1)[:, 1] < 0.09
    holed = inside_labels(v, f[keep], q)
    far_from_hole = clear & (q[:, 1] < 0.05)
    np.testing.assert_array_equal(holed[far_from_hole], r[far_from_hole] < 0.1)
    # two overlapping copies (a soup, no boolean): the union is inside, not parity
    v2 = np.concatenate([v, v + [0.05, 0, 0]])
    f2 = np.concatenate([f, f + len(v)])
    union = (r < 0.1) | (np.linalg.norm(q - [0.05, 0, 0], axis=1) < 0.1)
    margin = clear & (np.abs(np.linalg.norm(q - [0.05, 0, 0], axis=1) - 0.1) > 0.01)
    np.testing.assert_array_equal(inside_labels(v2, f2, q)[margin], union[margin])


def test_check_inside_accepts_solids_and_rejects_sheets(sphere):
    v, f = sphere
    centres = v[f].mean(axis=1)
    ok = check_inside(v, f)
    assert ok.decidable and not ok.inverted and ok.clear_fraction > 0.99
    inverted = check_inside(v, f[:, ::-1])
    assert inverted.decidable and inverted.inverted
    open_neck = check_inside(v, f[centres[:, 1] > -0.07])
    assert open_neck.decidable, open_neck.reason
    hemisphere = check_inside(v, f[centres[:, 1] > 0])
    assert not hemisphere.decidable and "cannot be decided" in hemisphere.reason
    plane = trimesh.creation.box(extents=(0.2, 0.2, 0.2)).subdivide()
    front = plane.faces[plane.triangles_center[:, 2] > 0.099]
    flat = check_inside(plane.vertices, front)
    assert not flat.decidable and "flat sheet" in flat.reason


def test_sample_surface_is_area_uniform_and_seeded(sphere):
    v, f = sphere
    a, fa, ba = sample_surface(v, f, 2000, np.random.default_rng(5))
    b, _, _ = sample_surface(v, f, 2000, np.random.default_rng(5))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(ba.sum(axis=1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 0.1, atol=0.0005)
    assert abs(np.mean(a[:, 1] > 0) - 0.5) < 0.05
