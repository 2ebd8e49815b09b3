"""Per-part quadric simplification to triangle budgets, with vertex maps to the source."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.geometry.lod import build_lods, drop_fins, part_budgets


@pytest.fixture(scope="module")
def head_with_eyes():
    """A 20480-face ellipsoid 'skin' and two 1280-face 'eyes', as separate parts."""
    skin = trimesh.creation.icosphere(subdivisions=5)
    skin.vertices *= [0.08, 0.11, 0.1]
    meshes, parts = [skin], [0]
    for k, x in enumerate((0.03, -0.03)):
        eye = trimesh.creation.icosphere(subdivisions=3, radius=0.012)
        eye.vertices += [x, 0.03, 0.095]
        meshes.append(eye)
        parts.append(k + 1)
    points, faces, part_ids = [], [], []
    offset = 0
    for mesh, part in zip(meshes, parts, strict=True):
        points.append(np.asarray(mesh.vertices, np.float32))
        faces.append(np.asarray(mesh.faces, np.int32) + offset)
        part_ids.append(np.full(len(mesh.faces), part, np.int32))
        offset += len(mesh.vertices)
    return np.concatenate(points), np.concatenate(faces), np.concatenate(part_ids)


def test_face_counts_within_5_percent_of_the_budgets_and_parts_kept(head_with_eyes):
    points, faces, parts = head_with_eyes
    budgets = (6000, 2000, 600, 150)
    lods = build_lods(points, faces, parts, ("skin", "left_eye", "right_eye"), budgets)
    assert [lod.name for lod in lods] == ["lod0", "lod1", "lod2", "lod3"]
    for lod, budget in zip(lods, budgets, strict=True):
        assert abs(lod.n_faces - budget) <= 0.05 * budget, (lod.name, lod.n_faces)
        assert set(lod.part_faces()) == {"skin", "left_eye", "right_eye"}
        assert lod.watertight
        # parts stay separate meshes: no vertex is shared between parts
        owner = np.full(lod.n_points, -1)
        for k in range(3):
            used = np.unique(lod.faces[lod.part_ids == k])
            assert np.all(owner[used] == -1)
            owner[used] = k


def test_vertex_maps_point_back_to_the_source(head_with_eyes):
    points, faces, parts = head_with_eyes
    lods = build_lods(points, faces, parts, ("skin", "left_eye", "right_eye"), (3000, 500))
    for lod in lods:
        assert lod.collapse_map.shape == (len(points),)
        assert lod.collapse_map.min() >= 0 and lod.collapse_map.max() < lod.n_points
        assert lod.source_vertex.shape == (lod.n_points,)
        # every LOD vertex stands for a source vertex that was collapsed into it
        assert np.all(lod.collapse_map[lod.source_vertex] == np.arange(lod.n_points))
        # and parts are respected by the maps
        src_part = np.zeros(len(points), int)
        src_part[faces.reshape(-1)] = np.repeat(parts, 3)
        lod_part = np.zeros(lod.n_points, int)
        lod_part[lod.faces.reshape(-1)] = np.repeat(lod.part_ids, 3)
        assert np.all(lod_part[lod.collapse_map] == src_part)
        # the carried attribute (here the position itself) stays close
        dist = np.linalg.norm(lod.points - points[lod.source_vertex], axis=1)
        assert dist.max() < 0.02


def test_budget_is_shared_by_area_with_a_floor():
    assert part_budgets([0.9, 0.05, 0.05], 1000) == [900, 50, 50]
    assert part_budgets([0.98, 0.01, 0.01], 400, min_faces=16) == [368, 16, 16]
    assert sum(part_budgets([3.0, 1.0], 801)) == 801


def test_budgets_must_decrease(head_with_eyes):
    points, faces, parts = head_with_eyes
    with pytest.raises(ValueError, match="decreasing"):
        build_lods(points, faces, parts, ("skin", "left_eye", "right_eye"), (500, 800))


def test_drop_fins_removes_opposite_pairs_and_duplicates():
    faces = np.array([[0, 1, 2], [2, 1, 0], [1, 2, 3], [2, 3, 1], [3, 4, 5]])
    np.testing.assert_array_equal(drop_fins(faces), [False, False, True, False, True])
