"""MISE + marching cubes on analytic occupancies: accuracy, savings, parts, closure."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry.extract import (
    Grid,
    dense_occupancy,
    extract_surface,
    face_components,
    grid_around,
    is_watertight,
    mise_occupancy,
    refinement_levels,
)

CENTRE = np.array([0.05, -0.02, 0.03])
RADIUS = 0.5


def sphere(points: np.ndarray) -> np.ndarray:
    """Logit 20 × signed distance to a sphere of radius 0.5 (positive inside)."""
    return ((RADIUS - np.linalg.norm(points - CENTRE, axis=1)) * 20.0).astype(np.float32)


def head_and_eyes(points: np.ndarray) -> np.ndarray:
    """An ellipsoid 'head' with a void inside, two separate 'eyes' and a tiny blob."""
    p = np.asarray(points, dtype=np.float64)
    head = 1.0 - np.linalg.norm(p / [0.45, 0.6, 0.5], axis=1)
    void = np.linalg.norm(p - [0.0, 0.1, 0.0], axis=1) - 0.12
    eye_l = 0.09 - np.linalg.norm(p - [0.25, 0.2, 0.6], axis=1)
    eye_r = 0.09 - np.linalg.norm(p - [-0.25, 0.2, 0.6], axis=1)
    blob = 0.02 - np.linalg.norm(p - [0.0, -0.7, 0.0], axis=1)
    return (np.maximum.reduce([np.minimum(head, void), eye_l, eye_r, blob]) * 20.0).astype(np.float32)


def cube_grid(resolution: int, half: float = 0.6) -> Grid:
    return grid_around(np.array([[-half] * 3, [half] * 3]), resolution, margin=1.0)


def test_sphere_matches_the_analytic_radius_at_64():
    surf = extract_surface(sphere, cube_grid(64), start=16)
    r = np.linalg.norm(surf.points - CENTRE, axis=1)
    assert abs(r.mean() - RADIUS) / RADIUS < 0.01
    assert np.abs(r - RADIUS).max() / RADIUS < 0.01
    assert surf.watertight and surf.part_names == ("skin",)
    tri = surf.points[surf.faces].astype(np.float64)
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    assert volume == pytest.approx(4.0 / 3.0 * np.pi * RADIUS**3, rel=0.01)  # positive: wound outwards


def test_mise_equals_dense_with_far_fewer_evaluations():
    grid = cube_grid(64)
    dense = extract_surface(sphere, grid, dense=True)
    mise = extract_surface(sphere, grid, start=16)
    np.testing.assert_array_equal(mise.points, dense.points)
    np.testing.assert_array_equal(mise.faces, dense.faces)
    assert dense.n_evaluations == 65**3
    assert mise.n_evaluations < 0.5 * dense.n_evaluations


def test_no_final_dilation_saves_evaluations_and_keeps_the_surface_within_a_fraction_of_a_cell():
    grid = cube_grid(128)
    dense = extract_surface(head_and_eyes, grid, dense=True)
    full = mise_occupancy(head_and_eyes, grid, 16)
    lean = mise_occupancy(head_and_eyes, grid, 16, final_dilation=0)
    assert lean.n_evaluations < 0.75 * full.n_evaluations
    assert lean.level_evaluations[:-1] == full.level_evaluations[:-1]  # only the last level changes
    surf = extract_surface(head_and_eyes, grid, start=16, final_dilation=0)
    assert surf.part_names == dense.part_names and surf.watertight
    from scipy.spatial import cKDTree

    there, _ = cKDTree(dense.points).query(surf.points)
    back, _ = cKDTree(surf.points).query(dense.points)
    assert max(there.max(), back.max()) < 0.25 * grid.spacing


def test_mise_values_agree_with_dense_near_the_surface():
    grid = cube_grid(32)
    dense = dense_occupancy(sphere, grid)
    mise = mise_occupancy(sphere, grid, 8)
    assert mise.start_resolution == 8 and len(mise.level_evaluations) == 3
    np.testing.assert_array_equal(mise.values[mise.evaluated], dense.values[mise.evaluated])
    # unevaluated points keep the sign of the field
    assert np.all(np.sign(mise.values[~mise.evaluated]) == np.sign(dense.values[~mise.evaluated]))


def test_refinement_levels():
    assert refinement_levels(256, 32) == 3
    assert refinement_levels(256, 16) == 4
    assert refinement_levels(48, 16) == 1
    assert refinement_levels(100, 32) == 1  # 50 cells at the coarsest level
    assert refinement_levels(20, 32) == 0


def test_keeps_head_and_eyes_names_them_and_drops_voids_and_blobs():
    anchors = {"left_eye": np.array([0.25, 0.2, 0.62]), "right_eye": np.array([-0.25, 0.2, 0.62])}
    surf = extract_surface(head_and_eyes, cube_grid(64, 0.8), start=16, anchors=anchors)
    assert surf.part_names == ("skin", "left_eye", "right_eye") or surf.part_names == ("skin", "right_eye", "left_eye")
    parts = surf.part_faces()
    for name in ("left_eye", "right_eye"):
        centre = surf.points[np.unique(surf.faces[parts[name]])].mean(axis=0)
        assert np.linalg.norm(centre - anchors[name]) < 0.05
    _, n_comp = face_components(surf.faces, len(surf.points))
    assert n_comp == 3  # the void's inner wall and the tiny blob are gone
    assert surf.watertight


def test_a_surface_cut_by_the_grid_is_closed():
    def slab(points: np.ndarray) -> np.ndarray:
        return ((0.3 - np.abs(points[:, 1])) * 10.0).astype(np.float32)  # infinite in x and z

    surf = extract_surface(slab, cube_grid(24), start=8)
    assert surf.faces.shape[0] > 0 and surf.watertight


def test_nothing_inside_gives_an_empty_surface():
    surf = extract_surface(lambda p: -np.ones(len(p), np.float32), cube_grid(16), start=8)
    assert surf.faces.shape == (0, 3)
    assert not is_watertight(surf.faces)


def test_bad_occupancy_output_is_an_error():
    with pytest.raises(ValueError, match="non-finite"):
        extract_surface(lambda p: np.full(len(p), np.nan, np.float32), cube_grid(16), start=8)
    with pytest.raises(ValueError, match="values for"):
        extract_surface(lambda p: np.zeros(3, np.float32), cube_grid(16), start=8)


def test_drop_unanchored_removes_a_large_blob_in_empty_space_but_keeps_the_eyes():
    from pipeline.geometry.extract import select_parts

    def with_big_blob(points: np.ndarray) -> np.ndarray:  # a blob beside the head, large enough to be a part
        p = np.asarray(points, dtype=np.float64)
        blob = (0.12 - np.linalg.norm(p - [0.62, -0.3, 0.0], axis=1)) * 20.0
        return np.maximum(head_and_eyes(points), blob.astype(np.float32))

    anchors = {"left_eye": np.array([0.25, 0.2, 0.62]), "right_eye": np.array([-0.25, 0.2, 0.62])}
    loose = extract_surface(with_big_blob, cube_grid(64, 0.8), start=16, anchors=anchors)
    assert len(loose.part_names) == 4 and any(n.startswith("part_") for n in loose.part_names)  # kept by default
    _, part, names = select_parts(loose.points, loose.faces, anchors=anchors, drop_unanchored=True)
    assert sorted(names) == ["left_eye", "right_eye", "skin"] and set(part.tolist()) == {0, 1, 2}
