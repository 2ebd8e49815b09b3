"""xatlas atlases: indexed faceVarying UVs in [0, 1], mesh order kept, charts never overlap."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.geometry.bake import rasterize_uv
from pipeline.geometry.uv import chart_ids, unwrap


@pytest.fixture(scope="module")
def ellipsoid():
    mesh = trimesh.creation.icosphere(subdivisions=3)
    points = (np.asarray(mesh.vertices) * [0.08, 0.11, 0.1]).astype(np.float32)
    return points, np.asarray(mesh.faces, np.int32)


@pytest.mark.parametrize("size", [64, 256])
def test_uvs_in_unit_square_and_no_texel_in_two_charts(ellipsoid, size):
    points, faces = ellipsoid
    layout = unwrap(points, faces, size, padding=2)
    assert layout.uv_faces.shape == faces.shape
    assert layout.uvs.min() >= 0.0 and layout.uvs.max() <= 1.0
    assert layout.size == size and layout.n_charts >= 2
    charts = chart_ids(layout.uv_faces, len(layout.uvs))
    hits = rasterize_uv(layout.uvs, layout.uv_faces, size)
    assert hits.pixel.size > 0.3 * size * size  # the charts are packed, not tiny
    pairs = np.unique(np.stack([hits.pixel, charts[hits.face]], axis=1), axis=0)
    charts_per_texel = np.bincount(pairs[:, 0], minlength=size * size)
    assert charts_per_texel.max() == 1


def test_layout_keeps_the_mesh_vertices(ellipsoid):
    points, faces = ellipsoid
    layout = unwrap(points, faces, 128)
    # every UV index is used by corners of a single mesh vertex (a seam splits UVs, never points)
    owner = np.full(len(layout.uvs), -1)
    owner[layout.uv_faces.reshape(-1)] = faces.reshape(-1)
    again = np.full(len(layout.uvs), -1)
    again[layout.uv_faces.reshape(-1)[::-1]] = faces.reshape(-1)[::-1]
    np.testing.assert_array_equal(owner, again)


def test_rasterizer_covers_a_square_exactly_once():
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    uv_faces = np.array([[0, 1, 2], [0, 2, 3]])
    hits = rasterize_uv(uvs, uv_faces, 16)
    np.testing.assert_array_equal(np.sort(hits.pixel), np.arange(256))
    assert np.all(hits.bary >= -1e-9) and np.allclose(hits.bary.sum(axis=1), 1.0)
