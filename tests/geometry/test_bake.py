"""Baking: constant albedo stays constant, a mesh against itself bakes a flat normal map."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.geometry.attributes import vertex_normals
from pipeline.geometry.bake import (
    FLAT_NORMAL,
    bake_maps,
    encode_tangent_normals,
    face_lattice,
    lattice_interpolate,
    locate,
    surface_locator,
    tangent_frames,
    texel_samples,
)
from pipeline.geometry.lod import build_lods
from pipeline.geometry.uv import unwrap

SIZE = 128


@pytest.fixture(scope="module")
def source():
    mesh = trimesh.creation.icosphere(subdivisions=5)
    return (np.asarray(mesh.vertices) * [0.5, 0.7, 0.6]).astype(np.float32), np.asarray(mesh.faces, np.int32)


@pytest.fixture(scope="module")
def lod(source):
    points, faces = source
    level = build_lods(points, faces, budgets=(600,))[0]
    layout = unwrap(level.points, level.faces, SIZE, padding=2)
    return level.points, level.faces, vertex_normals(level.points, level.faces), layout


@pytest.mark.parametrize("sample_spacing", [None, 0.02])
def test_constant_colour_bakes_a_constant_albedo(source, lod, sample_spacing):
    points, faces, normals, layout = lod
    locator = surface_locator(*source)
    colour = np.array([0.8, 0.55, 0.4])
    maps = bake_maps(
        points, faces, normals, layout.uvs, layout.uv_faces, SIZE, locator,
        lambda p: np.tile(colour, (len(p), 1)), vertex_normals(*source),
        padding=2, sample_spacing=sample_spacing,
    )  # fmt: skip
    assert maps.covered.sum() > 0.3 * SIZE * SIZE
    np.testing.assert_allclose(maps.albedo[maps.covered], np.broadcast_to(colour, (maps.covered.sum(), 3)), atol=1e-6)
    np.testing.assert_allclose(maps.albedo.reshape(-1, 3), np.broadcast_to(colour, (SIZE * SIZE, 3)), atol=1e-6)
    assert maps.max_distance < 0.05  # the LOD stays close to its source


@pytest.mark.parametrize("as_callable", [False, True])
def test_normal_map_of_a_mesh_against_itself_is_flat(lod, as_callable):
    points, faces, normals, layout = lod
    locator = surface_locator(points, faces)
    if as_callable:

        def field(p):
            hits = locate(locator, p)
            return np.einsum("nk,nkd->nd", hits.bary, normals[faces[hits.face]].astype(np.float64))
    else:
        field = normals
    maps = bake_maps(
        points, faces, normals, layout.uvs, layout.uv_faces, SIZE, locator, np.zeros((len(points), 3)), field
    )
    np.testing.assert_allclose(
        maps.normal[maps.covered], np.broadcast_to(FLAT_NORMAL, (maps.covered.sum(), 3)), atol=1e-5
    )
    np.testing.assert_allclose(maps.normal.reshape(-1, 3), np.broadcast_to(FLAT_NORMAL, (SIZE * SIZE, 3)), atol=1e-5)


def test_tangent_space_encoding_round_trips_through_the_decoder(lod):
    points, faces, normals, layout = lod
    frames = tangent_frames(points, faces, normals, layout.uvs, layout.uv_faces)
    samples = texel_samples(layout.uvs, layout.uv_faces, SIZE)
    b = samples.bary[:, :, None]
    n = np.sum(b * frames.normals[samples.face], axis=1)
    t = np.sum(b * frames.tangents[samples.face][:, :, :3], axis=1)
    w = np.sign(np.sum(samples.bary * frames.tangents[samples.face][:, :, 3], axis=1))
    rng = np.random.default_rng(0)
    n_hat = n / np.linalg.norm(n, axis=1, keepdims=True)
    detail = n_hat + 0.4 * rng.normal(size=n.shape)
    detail /= np.linalg.norm(detail, axis=1, keepdims=True)
    rgb = encode_tangent_normals(detail, n, t, w)
    ts = rgb * 2.0 - 1.0
    # glTF / MikkTSpace decoder: T orthogonalised against N, B = w · cross(N, T)
    t_o = t - n_hat * np.sum(t * n_hat, axis=1, keepdims=True)
    t_o /= np.linalg.norm(t_o, axis=1, keepdims=True)
    bit = w[:, None] * np.cross(n_hat, t_o)
    decoded = ts[:, :1] * t_o + ts[:, 1:2] * bit + ts[:, 2:] * n_hat
    decoded /= np.linalg.norm(decoded, axis=1, keepdims=True)
    np.testing.assert_allclose(decoded, detail, atol=1e-6)


def test_detail_normals_tilted_up_in_v_encode_positive_green(lod):
    """OpenGL convention: a normal leaning towards +V (the image's up) has G > 0.5."""
    points, faces, normals, layout = lod
    frames = tangent_frames(points, faces, normals, layout.uvs, layout.uv_faces)
    n = frames.normals[:, 0]
    t = frames.tangents[:, 0, :3]
    w = frames.tangents[:, 0, 3]
    bit = w[:, None] * np.cross(n, t)
    rgb = encode_tangent_normals(n + 0.5 * bit, n, t, w)
    assert np.all(rgb[:, 1] > 0.6) and np.allclose(rgb[:, 0], 0.5, atol=0.05)


def test_lattice_interpolation_is_exact_for_linear_fields(source):
    points, faces = source
    lattice = face_lattice(points, faces[:50], np.linspace(0.001, 0.1, 50))
    coeff = np.random.default_rng(1).normal(size=(3, 2))
    rng = np.random.default_rng(2)
    face = rng.integers(0, 50, 500)
    bary = rng.dirichlet([1, 1, 1], 500)
    query = np.einsum("nk,nkd->nd", bary, points[faces[face]].astype(np.float64))
    got = lattice_interpolate(lattice, lattice.points @ coeff, face, bary)
    np.testing.assert_allclose(got, query @ coeff, atol=1e-5)


def test_locate_returns_points_on_the_surface(source):
    points, faces = source
    locator = surface_locator(points, faces)
    rng = np.random.default_rng(3)
    face = rng.integers(0, len(faces), 2000)
    bary = rng.dirichlet([1, 1, 1], 2000)
    on = np.einsum("nk,nkd->nd", bary, points[faces[face]].astype(np.float64))
    hits = locate(locator, on)
    np.testing.assert_allclose(hits.points, on, atol=1e-6)
    off = locate(locator, on * 1.01)  # slightly outside: lands back near the surface
    assert np.linalg.norm(off.points - on, axis=1).max() < 0.02


def test_texels_of_a_grouped_face_read_only_their_own_group():
    """An eyeball's texels read the eyeball, not the lid that lies closer to them."""
    from pipeline.geometry.bake import bake_maps, group_locators, surface_locator

    quad = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    lid = np.column_stack([quad, np.zeros(4)])  # group 0, red, at z = 0
    eye = np.column_stack([quad, np.full(4, 0.01)])  # group 1, blue, at z = 0.01
    source = np.vstack([lid, eye])
    source_faces = np.vstack([faces, faces + 4])
    colour = np.array([[1.0, 0.0, 0.0]] * 4 + [[0.0, 0.0, 1.0]] * 4)
    up = np.tile([0.0, 0.0, 1.0], (8, 1))
    locator = surface_locator(source, source_faces)
    lod = np.column_stack([quad, np.full(4, 0.004)])  # an eyeball LOD face, nearer the lid
    args = (lod, faces, up[:4], quad, faces, 16, locator, colour, up)
    plain = bake_maps(*args, padding=0)
    grouped = bake_maps(*args, padding=0, groups=(group_locators(locator, np.array([0, 0, 1, 1])), np.array([1, 1])))
    inside = plain.covered
    assert np.allclose(plain.albedo[inside], [1.0, 0.0, 0.0], atol=1e-3)  # the nearest surface: the lid
    assert np.allclose(grouped.albedo[inside], [0.0, 0.0, 1.0], atol=1e-3)  # its own: the eyeball
