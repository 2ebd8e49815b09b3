"""Scan ingest: every format loads into the model frame; bad scans are skipped with one-line reasons."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import trimesh
from scan_fixtures import (
    posed_vertices,
    random_params,
    save_tiny_model,
    two_tone_image,
    write_bad_corpus,
    write_dataset,
    write_flame_pickle,
    write_glb_scan,
    write_obj_scan,
    write_ply_scan,
)

from pipeline.data.prepare import sample_colors
from pipeline.data.scans import (
    ScanError,
    iter_dataset,
    list_dataset,
    load_flame_params,
    load_scan,
    save_flame_params,
)
from pipeline.model.head_model import load_head_model


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return load_head_model(save_tiny_model(tmp_path_factory.mktemp("model") / "tiny.npz"))


@pytest.fixture(scope="module")
def posed(model):
    params = random_params(1)
    return posed_vertices(model, params), np.asarray(model.faces, np.int64), params


def _top_bottom_colors(scan):
    """Mean colour of the vertices' top and bottom fifth, sampled at the vertices themselves."""
    rng = np.random.default_rng(0)
    face = rng.integers(0, len(scan.faces), 4000)
    bary = rng.dirichlet([1, 1, 1], 4000)
    points = np.einsum("nk,nkc->nc", bary, scan.vertices[scan.faces[face]])
    colors = sample_colors(scan, face, bary)
    y = points[:, 1]
    return colors[y > np.quantile(y, 0.8)].mean(axis=0), colors[y < np.quantile(y, 0.2)].mean(axis=0)


def test_obj_with_mtl_and_png_loads_textured(tmp_path, posed):
    verts, faces, params = posed
    path = write_obj_scan(tmp_path / "a", "a", verts, faces)
    save_flame_params(tmp_path / "a" / "a_flame.npz", params)
    scan = load_scan(path, tmp_path / "a" / "a_flame.npz")
    assert scan.vertices.shape == verts.shape and scan.faces.shape == faces.shape
    np.testing.assert_allclose(scan.vertices, verts, atol=1e-6)  # scale 1, transl 0: model frame as is
    assert scan.texture is not None and scan.texture.shape == (16, 16, 3) and scan.texture.dtype == np.float32
    assert scan.uvs is not None and scan.uv_faces is not None and scan.uv_faces.shape == faces.shape
    assert {p.suffix for p in scan.files} == {".obj", ".mtl", ".png", ".npz"}
    top, bottom = _top_bottom_colors(scan)
    np.testing.assert_allclose(top, [1, 0, 0], atol=0.05)
    np.testing.assert_allclose(bottom, [0, 0, 1], atol=0.05)


def test_obj_quads_negative_indices_and_vertex_colors(tmp_path):
    """A hand-written cube: quads, relative indices, ``v x y z r g b``, centimetres, no params."""
    corners = np.array([[x, y, z] for x in (0, 20) for y in (0, 20) for z in (0, 20)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = [f"v {x} {y} {z} 255 128 0" for x, y, z in corners]
    lines += ["f " + " ".join(str(i - 8) for i in q) for q in quads]  # -8..-1 = vertices 1..8
    path = tmp_path / "cube.obj"
    path.write_text("\n".join(lines) + "\n")
    scan = load_scan(path)
    assert len(scan.faces) == 12
    np.testing.assert_allclose(np.ptp(scan.vertices, axis=0), [0.2, 0.2, 0.2])  # cm → m
    np.testing.assert_allclose(scan.vertices[:, [0, 2]].min(axis=0), [-0.1, -0.1])  # centred in x/z
    assert scan.normalization.rule.startswith("units: cm")
    np.testing.assert_allclose(scan.normalization.to_scan(scan.vertices), corners, atol=1e-9)
    np.testing.assert_allclose(scan.vertex_colors[0], [1.0, 128 / 255, 0.0], atol=1e-6)
    # outward winding in this file? Either way the loaded faces are outward
    assert trimesh.Trimesh(scan.vertices, scan.faces, process=False).volume > 0


def test_ply_with_vertex_colors_loads(tmp_path, posed):
    verts, faces, _ = posed
    path = write_ply_scan(tmp_path / "p", "p", verts * 1000.0, faces)  # millimetres, unfitted
    scan = load_scan(path)
    assert scan.texture is None and scan.vertex_colors is not None
    np.testing.assert_allclose(
        scan.vertex_colors, np.tile([200 / 255, 100 / 255, 50 / 255], (len(verts), 1)), atol=1e-6
    )
    assert scan.normalization.scale == pytest.approx(1e-3)
    np.testing.assert_allclose(np.ptp(scan.vertices, axis=0), np.ptp(verts, axis=0), rtol=1e-6)


def test_glb_with_texture_loads(tmp_path, posed):
    verts, faces, _ = posed
    path = write_glb_scan(tmp_path / "g", "g", verts, faces)
    scan = load_scan(path)
    assert scan.texture is not None and len(scan.faces) == len(faces)
    top, bottom = _top_bottom_colors(scan)
    np.testing.assert_allclose(top, [1, 0, 0], atol=0.05)
    np.testing.assert_allclose(bottom, [0, 0, 1], atol=0.05)


def test_faceverse_layout_with_pickled_params(tmp_path, model):
    """FaceVerse frame (y/z flipped, z centred, mm) + a py2-style pkl → the fit's own vertices."""
    params = random_params(2)
    verts = posed_vertices(model, params)
    scale = 1000.0
    transl = np.array([3.0, -40.0, 0.0])
    in_frame = scale * verts + transl
    transl[2] = -(in_frame[:, 2].max() + in_frame[:, 2].min()) / 2  # GANHead centres z before fitting
    in_frame = scale * verts + transl
    raw = in_frame @ np.diag([1.0, -1.0, -1.0])  # the file is y down, z back
    raw[:, 2] += 17.0  # any z offset: GANHead subtracts the z mid-range
    write_obj_scan(tmp_path / "faceverse_dataset" / "001_01", "001_01", raw, np.asarray(model.faces))
    (tmp_path / "flame_params").mkdir()
    write_flame_pickle(tmp_path / "flame_params" / "001_01_flame.pkl", params, scale, transl)
    results = list(iter_dataset(tmp_path))
    assert [r.skipped for r in results] == [None]
    scan = results[0].scan
    assert scan.layout == "faceverse" and scan.flame is not None
    np.testing.assert_allclose(scan.flame.betas, params.betas, atol=1e-6)
    np.testing.assert_allclose(scan.flame.expression, params.expression, atol=1e-6)
    np.testing.assert_allclose(scan.vertices, verts, atol=1e-6)
    np.testing.assert_allclose(scan.normalization.to_scan(scan.vertices), raw, atol=1e-5)


def test_flame_params_npz_json_pkl_agree_and_bad_pickle_is_refused(tmp_path):
    params = random_params(3)
    save_flame_params(tmp_path / "a.npz", params)
    arrays = {k: v.tolist() for k, v in params.arrays().items()}
    (tmp_path / "a.json").write_text(json.dumps(arrays))
    write_flame_pickle(tmp_path / "a.pkl", params, 1.0, np.zeros(3))
    loaded = [load_flame_params(tmp_path / f"a.{ext}") for ext in ("npz", "json", "pkl")]
    for other in loaded[1:]:
        for key in ("betas", "expression", "pose", "transl"):
            np.testing.assert_allclose(getattr(other, key), getattr(loaded[0], key), atol=1e-6)
        assert other.scale == loaded[0].scale == 1.0

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"betas": Evil()}, protocol=2))
    with pytest.raises(ScanError, match="refused global"):
        load_flame_params(tmp_path / "evil.pkl")
    np.savez(tmp_path / "obj.npz", betas=np.array([object()], dtype=object))
    with pytest.raises(ScanError, match="pickled"):
        load_flame_params(tmp_path / "obj.npz")
    (tmp_path / "short.json").write_text(json.dumps({**arrays, "pose": [0.0] * 6}))
    with pytest.raises(ScanError, match="pose: expected 15"):
        load_flame_params(tmp_path / "short.json")


def test_inward_wound_faces_are_flipped(tmp_path, posed):
    verts, faces, _ = posed
    path = write_ply_scan(tmp_path / "i", "i", verts, faces[:, ::-1])
    scan = load_scan(path)
    assert any("flipped" in w for w in scan.warnings)
    assert trimesh.Trimesh(scan.vertices, scan.faces, process=False).volume > 0


def test_bad_scan_corpus_is_skipped_with_reasons(tmp_path, model):
    bad = write_bad_corpus(tmp_path, model)
    results = {r.id: r for r in iter_dataset(tmp_path)}
    assert results["good_obj"].scan is not None and results["good_ply"].scan is not None
    for scan_id, fragment in bad.items():
        skipped = results[scan_id].skipped
        assert skipped is not None, scan_id
        assert fragment in skipped.line, (scan_id, skipped.line)
        assert "\n" not in skipped.line
        assert skipped.line.count(": ") >= 2  # <path>: <field>: <what>
    assert not (tmp_path.parent / "escape").exists()


def test_listing_without_index_uses_folders_and_finds_params(tmp_path, model):
    write_dataset(tmp_path, model, [("b", "ply"), ("a", "glb")])
    (tmp_path / "index.csv").unlink()
    listing = list_dataset(tmp_path)
    assert [e.id for e in listing.entries] == ["a", "b"]
    assert all(e.params_path is not None and e.params_path.name == f"{e.id}_flame.npz" for e in listing.entries)
    assert listing.entries[0].files()[0].name == "a.glb"


def test_obj_with_a_textured_and_a_colour_only_material_packs_an_atlas(tmp_path):
    """Top half of a box textured (red/blue PNG, sampled at v = 0.75: red), bottom half Kd green, no UVs."""
    box = trimesh.creation.box(extents=(0.2, 0.25, 0.2)).subdivide()
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    top = box.triangles_center[:, 1] > 0
    lines = ["mtllib m.mtl"] + [f"v {x} {y} {z}" for x, y, z in v] + ["vt 0.5 0.75"]
    lines += ["usemtl tex"] + [f"f {a + 1}/1 {b + 1}/1 {c + 1}/1" for a, b, c in f[top]]
    lines += ["usemtl green"] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f[~top]]
    (tmp_path / "m.obj").write_text("\n".join(lines) + "\n")
    (tmp_path / "m.mtl").write_text("newmtl tex\nKd 0.8 0.8 0.8\nmap_Kd -s 1 1 1 tex.png\n\nnewmtl green\nKd 0 1 0\n")
    two_tone_image().save(tmp_path / "tex.png")
    scan = load_scan(tmp_path / "m.obj")
    assert scan.texture is not None and scan.texture.shape[0] == 16 + 2  # the PNG and a solid tile, stacked
    colors = sample_colors(scan, np.arange(len(f)), np.full((len(f), 3), 1 / 3))  # faces in file order
    np.testing.assert_allclose(colors[: top.sum()], np.tile([1, 0, 0], (top.sum(), 1)), atol=1e-6)
    np.testing.assert_allclose(colors[top.sum() :], np.tile([0, 1, 0], ((~top).sum(), 1)), atol=1e-6)
