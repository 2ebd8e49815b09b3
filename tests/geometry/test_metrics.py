"""The surface metrics on shapes whose values are known analytically (docs/data.md §7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from pipeline.geometry.metrics import (
    CROP_MARGIN,
    ColoredMesh,
    compare_meshes,
    compare_regions,
    crop_above,
    crop_plane,
    nearest_pairs,
    normalize_by_gt,
    sample_with_colors,
    texture_lookup,
)

N = 40_000


def sphere(radius: float, color: tuple[float, float, float] | None = None, centre=(0.0, 0.0, 0.0)) -> ColoredMesh:
    mesh = trimesh.creation.icosphere(subdivisions=5)
    v = np.asarray(mesh.vertices) * radius + np.asarray(centre)
    colors = None if color is None else np.tile(np.asarray(color, np.float64), (len(v), 1))
    return ColoredMesh(v, np.asarray(mesh.faces), vertex_colors=colors)


def plate(z: float = 0.0) -> ColoredMesh:
    """A unit square in the xy plane at height z, normal +z, finely triangulated."""
    grid = np.linspace(-0.5, 0.5, 21)
    xs, ys = np.meshgrid(grid, grid, indexing="ij")
    v = np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)
    idx = np.arange(xs.size).reshape(xs.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return ColoredMesh(v, faces)


def sampling_noise(area: float, n: int) -> float:
    """E[ρ²] of the lateral offset to the nearest of n uniform samples on ``area`` (2D Poisson): 1 / (π density)."""
    return area / (math.pi * n)


def test_normalisation_maps_the_gt_bbox_to_unit_longest_side():
    gt = sphere(3.0, centre=(10.0, -2.0, 5.0))
    norm = normalize_by_gt(gt.vertices)
    v = norm.apply(gt.vertices)
    extent = v.max(axis=0) - v.min(axis=0)
    assert extent.max() == pytest.approx(1.0)
    np.testing.assert_allclose(0.5 * (v.max(axis=0) + v.min(axis=0)), 0.0, atol=1e-12)
    np.testing.assert_allclose(norm.invert(v), gt.vertices, atol=1e-12)


@pytest.mark.parametrize("r2, f005, f001", [(0.47, 100.0, 0.0), (0.4, 0.0, 0.0)])
def test_concentric_spheres_give_the_radius_gap(r2, f005, f001):
    r1 = 0.5
    gt, pred = sphere(r1), sphere(r2)
    m = compare_meshes(gt, pred, n=N, crop_margin=None)  # closed spheres: nothing to crop
    scale = normalize_by_gt(gt.vertices).scale
    gap = (r1 - r2) / scale
    # nearest-neighbour distance to a finite sample adds about E[ρ²] / (2 gap) to the exact gap
    noise = 0.5 * (
        sampling_noise(4 * math.pi * (r1 / scale) ** 2, N) + sampling_noise(4 * math.pi * (r2 / scale) ** 2, N)
    )
    assert m.chamfer_x100 == pytest.approx(100 * (gap + noise / (2 * gap)), rel=0.01)
    assert m.fscore_005 == pytest.approx(f005, abs=0.5)
    assert m.fscore_001 == pytest.approx(f001, abs=0.5)


def test_the_f_score_flips_with_tau_around_the_gap():
    gt, pred = sphere(0.5), sphere(0.44)  # gap 0.06 > 0.05 > 0.01
    assert compare_meshes(gt, pred, n=N, crop_margin=None).fscore_005 == pytest.approx(0.0, abs=0.5)
    gt, pred = sphere(0.5), sphere(0.495)  # gap 0.005 < 0.01
    m = compare_meshes(gt, pred, n=N, crop_margin=None)
    assert m.fscore_005 == pytest.approx(100.0, abs=0.01)
    assert m.fscore_001 > 90.0


def test_identical_meshes_differ_only_by_sampling_noise():
    gt = sphere(0.5, color=(0.2, 0.4, 0.1))
    m = compare_meshes(gt, gt, n=N)
    # mean distance between two independent samplings: ~ ½ / sqrt(density) (2D Poisson), here ~0.0044
    spacing = 0.5 / math.sqrt(N / (4 * math.pi * 0.25))
    assert 0 < m.chamfer_x100 < 100 * 1.5 * spacing
    assert m.fscore_005 == 100.0
    # no sample within 0.01 has probability exp(-density · π · 0.01²) ≈ 2 % at this density
    assert m.fscore_001 > 97.0
    assert m.color == pytest.approx(0.0, abs=1e-12) and m.color_tau == pytest.approx(0.0, abs=1e-12)
    assert m.n_gt > 0.97 * N and m.n_pred > 0.97 * N  # only the cap below the crop plane is dropped


def test_colour_distance_is_the_mean_absolute_channel_error():
    gt = sphere(0.5, color=(0.2, 0.4, 0.0))
    pred = sphere(0.5, color=(0.5, 0.4, 0.3))
    m = compare_meshes(gt, pred, n=10_000)
    assert m.color == pytest.approx((0.3 + 0.0 + 0.3) / 3)
    assert m.color_tau == pytest.approx(0.2)
    uncoloured = compare_meshes(gt, sphere(0.5), n=10_000)
    assert math.isnan(uncoloured.color) and uncoloured.summary()["color"] is None


def test_a_plate_shifted_along_its_normal_gives_the_shift():
    shift = 0.02
    m = compare_meshes(plate(0.0), plate(shift), n=N)
    noise = sampling_noise(1.0, N)
    assert m.chamfer_x100 == pytest.approx(100 * (shift + noise / (2 * shift)), rel=0.02)
    assert m.fscore_005 == pytest.approx(100.0, abs=0.1) and m.fscore_001 == pytest.approx(0.0, abs=0.1)


def test_a_shifted_sphere_gives_half_the_shift():
    # distance ≈ shift · |n · u|, and the mean of |n · u| over a sphere is ½
    shift = 0.04
    m = compare_meshes(sphere(0.5), sphere(0.5, centre=(shift, 0.0, 0.0)), n=N, crop_margin=None)
    assert 100 * shift / 2 < m.chamfer_x100 < 100 * shift / 2 * 1.2


def test_metrics_do_not_depend_on_the_common_frame():
    gt, pred = sphere(0.5, color=(0.1, 0.2, 0.3)), sphere(0.45, color=(0.3, 0.2, 0.1), centre=(0.01, 0.02, 0.0))
    a = compare_meshes(gt, pred, n=10_000)
    moved = [ColoredMesh(m.vertices * 7.0 + [1.0, 2.0, 3.0], m.faces, m.vertex_colors) for m in (gt, pred)]
    b = compare_meshes(*moved, n=10_000)
    for key in ("chamfer_x100", "fscore_005", "fscore_001", "color"):
        assert getattr(a, key) == pytest.approx(getattr(b, key), rel=1e-6, abs=1e-9)


def test_the_crop_drops_everything_below_the_bust_cut_and_is_recorded():
    gt = sphere(0.5)
    plane = crop_plane(normalize_by_gt(gt.vertices).apply(gt.vertices))
    assert plane == pytest.approx(-0.5 + CROP_MARGIN, abs=1e-6)
    # a prediction with an extra slab under the GT's cut is not penalised for it
    slab = trimesh.creation.box(extents=(2.0, 0.01, 2.0))
    slab.apply_translation((0.0, -0.7, 0.0))
    merged = trimesh.util.concatenate([trimesh.Trimesh(gt.vertices, gt.faces, process=False), slab])
    pred = ColoredMesh(np.asarray(merged.vertices), np.asarray(merged.faces))
    m, ref = compare_meshes(gt, pred, n=N), compare_meshes(gt, gt, n=N)
    assert m.chamfer_x100 == pytest.approx(ref.chamfer_x100, rel=0.1)
    assert m.crop_y == pytest.approx(plane) and m.crop_y_input == pytest.approx(plane)
    samples = sample_with_colors(pred, 5_000, 1, plane)
    assert crop_above(samples.points, plane).all() and len(samples.points) <= 5_000


def test_the_face_region_ignores_errors_elsewhere():
    gt = sphere(0.5, color=(0.5, 0.5, 0.5))
    v = gt.vertices.copy()
    dent = v[:, 0] < -0.1
    v[dent] *= 0.85  # the prediction is wrong on the -x side only
    pred = gt.with_vertices(v)
    face = gt.vertices[:, 0] > 0.2  # the region lies on the +x side
    result = compare_regions(gt, pred, n=N, face_mask=face)
    assert result.face is not None
    assert result.face.chamfer_x100 < 0.5 * result.full.chamfer_x100
    assert result.face.fscore_001 > result.full.fscore_001
    assert 0 < result.face.n_gt < result.full.n_gt and 0 < result.face.n_pred < result.full.n_pred
    assert compare_meshes(gt, pred, n=N, face_mask=face).chamfer_x100 == result.face.chamfer_x100
    with pytest.raises(ValueError, match="face_mask"):
        compare_regions(gt, pred, n=100, face_mask=face[:-1])


def test_seeds_make_the_result_deterministic_and_empty_sets_undefined():
    gt, pred = sphere(0.5, color=(0.2, 0.2, 0.2)), sphere(0.48, color=(0.3, 0.3, 0.3))
    assert compare_meshes(gt, pred, n=5_000).summary() == compare_meshes(gt, pred, n=5_000).summary()
    below = ColoredMesh(gt.vertices - [0.0, 5.0, 0.0], gt.faces)  # entirely under the crop plane
    m = compare_meshes(gt, below, n=2_000)
    assert m.n_pred == 0 and math.isnan(m.chamfer_x100) and m.fscore_005 == 0.0
    assert m.summary()["chamfer_x100"] is None
    pairs = nearest_pairs(np.zeros((0, 3)), np.ones((4, 3)))
    assert np.isinf(pairs.gt_dist).all()


def test_textured_meshes_are_sampled_through_their_uvs():
    tex = np.zeros((2, 2, 3), np.uint8)
    tex[0] = (255, 0, 0)  # top row (v = 1) red
    tex[1] = (0, 0, 255)
    uv = np.array([[0.5, 0.95], [0.5, 0.05]])
    np.testing.assert_allclose(texture_lookup(tex, uv), [[1, 0, 0], [0, 0, 1]], atol=1e-9)
    p = plate()
    uvs = p.vertices[:, :2] + 0.5  # v grows with y
    mesh = ColoredMesh(p.vertices, p.faces, uvs=uvs, texture=tex)
    s = sample_with_colors(mesh, 2_000, 0)
    top = s.points[:, 1] > 0.3
    assert (s.colors[top, 0] > 0.9).all() and (s.colors[s.points[:, 1] < -0.3, 2] > 0.9).all()
