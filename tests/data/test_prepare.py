"""``ganhead data prepare``: samples, pseudo ground truth, determinism, the content-hash cache, the CLI."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
import typer
from scan_fixtures import random_params, save_tiny_model, write_bad_corpus, write_dataset, write_ply_scan

from pipeline.cli.data_prepare import register
from pipeline.data.prepare import NO_FLAME_REASON, PrepareSettings, prepare_dataset
from pipeline.data.scans import save_flame_params
from pipeline.errors import WorkFailed
from pipeline.model.flame import FlameLayer, canonical_pose
from pipeline.model.head_model import load_head_model

POINTS = 1500
SETTINGS = PrepareSettings(points=POINTS, seed=7)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    return save_tiny_model(tmp_path_factory.mktemp("model") / "tiny.npz")


@pytest.fixture(scope="module")
def model(model_file):
    return load_head_model(model_file)


@pytest.fixture
def dataset(tmp_path, model):
    root = tmp_path / "data"
    params = write_dataset(root, model, [("s_obj", "obj"), ("s_ply", "ply"), ("s_glb", "glb")])
    return root, params


def _run(root, out, model_file, workers=1, settings=SETTINGS):
    return prepare_dataset(root, out, settings, workers=workers, head_model=model_file, progress=False)


def test_cache_files_hold_plain_arrays_with_the_documented_shapes(dataset, tmp_path, model_file, model):
    root, params = dataset
    result = _run(root, tmp_path / "cache", model_file)
    assert result.prepared == ["s_obj", "s_ply", "s_glb"] and not result.skipped
    with np.load(tmp_path / "cache" / "s_obj.npz", allow_pickle=False) as npz:
        d = {k: npz[k] for k in npz.files}
    n = POINTS
    assert d["occ_points"].shape == (2 * n, 3) and d["occ_points"].dtype == np.float32
    assert d["occ_labels"].shape == (2 * n,) and set(np.unique(d["occ_labels"])) <= {0, 1}
    assert 0.3 < d["occ_labels"][:n].mean() < 0.7  # near-surface: about half inside
    assert d["surface_points"].shape == d["surface_normals"].shape == d["surface_colors"].shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(d["surface_normals"], axis=1), 1.0, atol=1e-5)
    top = d["surface_points"][:, 1] > np.quantile(d["surface_points"][:, 1], 0.8)
    np.testing.assert_allclose(d["surface_colors"][top].mean(axis=0), [1, 0, 0], atol=0.05)  # texture's top half
    assert d["flame_params"].shape == (169,)
    np.testing.assert_allclose(d["flame_params"][19:119], params["s_obj"].betas)
    assert str(d["scan_id"]) == "s_obj" and str(d["head_model_sha256"]) == model.sha256
    # near-surface noise: σ = 1 % of the fitted head's size
    assert d["sigma"] == pytest.approx(0.01 * d["head_size"])
    # the uniform half fills the padded box
    uniform = d["occ_points"][n:]
    assert (uniform >= d["box_min"] - 1e-6).all() and (uniform <= d["box_max"] + 1e-6).all()


def test_pseudo_ground_truth_comes_from_the_fitted_head_model(dataset, tmp_path, model_file, model):
    root, params = dataset
    _run(root, tmp_path / "cache", model_file)
    with np.load(tmp_path / "cache" / "s_ply.npz", allow_pickle=False) as npz:
        d = {k: npz[k] for k in npz.files}
    n_rows = len(d["lbs_vertex"])
    tri = d["canonical_vertices"][model.faces]
    longest_edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max()
    for prefix, slack in (("near", 5 * d["sigma"]), ("surface", 0.0)):
        rows = d[f"{prefix}_lbs"]
        assert rows.shape == (POINTS,) and rows.min() >= 0 and rows.max() < n_rows
        weights = d["lbs_weights"][rows]
        np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-5)
        assert (d[f"{prefix}_lbs_distance"] < longest_edge + slack).all()  # the scan is the fit itself
    vid = d["lbs_vertex"]
    np.testing.assert_array_equal(d["lbs_weights"], model.weights[vid])
    np.testing.assert_array_equal(d["lbs_posedirs"], np.transpose(model.posedirs[vid], (0, 2, 1)))
    np.testing.assert_array_equal(d["lbs_expressions"], model.expression_dirs(50)[vid])
    assert d["lbs_posedirs"].shape == (n_rows, 36, 3) and d["lbs_expressions"].shape == (n_rows, 3, 50)
    layer = FlameLayer(model).double()
    betas = torch.from_numpy(params["s_ply"].betas.astype(np.float64))[None]
    with torch.no_grad():
        canonical = layer(betas, None, canonical_pose(1, torch.float64)).vertices[0].numpy()
    np.testing.assert_allclose(d["canonical_vertices"], canonical, atol=1e-6)
    np.testing.assert_allclose(d["lbs_canonical"], canonical[vid], atol=1e-6)


def test_prepare_is_deterministic_for_a_seed_and_any_worker_count(dataset, tmp_path, model_file):
    root, _ = dataset
    one = _run(root, tmp_path / "one", model_file, workers=1)
    two = _run(root, tmp_path / "two", model_file, workers=2)
    assert sorted(one.prepared) == sorted(two.prepared) == ["s_glb", "s_obj", "s_ply"]
    for scan_id in one.prepared:
        assert (tmp_path / "one" / f"{scan_id}.npz").read_bytes() == (tmp_path / "two" / f"{scan_id}.npz").read_bytes()
    other = _run(root, tmp_path / "other", model_file, settings=PrepareSettings(points=POINTS, seed=8))
    assert other.prepared
    with np.load(tmp_path / "one" / "s_obj.npz") as a, np.load(tmp_path / "other" / "s_obj.npz") as b:
        assert not np.array_equal(a["occ_points"], b["occ_points"])


def test_unchanged_scans_are_reused_and_a_changed_one_is_recomputed(dataset, tmp_path, model_file):
    root, params = dataset
    out = tmp_path / "cache"
    _run(root, out, model_file)
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")}
    again = _run(root, out, model_file)
    assert again.prepared == [] and sorted(again.reused) == ["s_glb", "s_obj", "s_ply"]
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")} == before
    changed = random_params(42)
    save_flame_params(root / "s_ply" / "s_ply_flame.npz", changed)
    third = _run(root, out, model_file)
    assert third.prepared == ["s_ply"] and sorted(third.reused) == ["s_glb", "s_obj"]
    index = json.loads((out / "index.json").read_text())
    assert sorted(index["scans"]) == ["s_glb", "s_obj", "s_ply"]
    # other settings give other keys: everything is recomputed
    fourth = _run(root, out, model_file, settings=PrepareSettings(points=POINTS + 1, seed=7))
    assert len(fourth.prepared) == 3
    # a removed scan's cache file goes away
    shutil.rmtree(root / "s_glb")
    (root / "index.csv").write_text("id,identity,expression,hair_family\ns_obj,,,\ns_ply,,,\n")
    fifth = _run(root, out, model_file, settings=PrepareSettings(points=POINTS + 1, seed=7))
    assert fifth.removed == ["s_glb"] and not (out / "s_glb.npz").exists()


def test_cli_skips_the_bad_corpus_and_unfitted_scans_reports_them_and_exits_1(tmp_path, model_file, model):
    root = tmp_path / "data"
    bad = write_bad_corpus(root, model)
    write_ply_scan(root / "unfitted", "unfitted", model.v_template.astype(np.float64), np.asarray(model.faces))
    with (root / "index.csv").open("a") as fh:
        fh.write("unfitted,,,\n")
    app = typer.Typer()  # stands in for `ganhead data`, a group of several commands
    app.callback()(lambda: None)
    register(app)
    out = tmp_path / "cache"
    args = ["prepare", str(root), "--out", str(out), "--points", "500", "--workers", "1"]
    with pytest.raises(WorkFailed) as err:
        app(args=[*args, "--flame-model", str(model_file)], standalone_mode=False)
    assert err.value.exit_code == 1 and f"{len(bad) + 1} scan(s) skipped" in err.value.message
    report = json.loads((out / "report.json").read_text())
    lines = {s["id"]: s["line"] for s in report["skipped"]}
    assert lines["unfitted"].endswith(f"flame: {NO_FLAME_REASON}")
    for scan_id, fragment in bad.items():
        assert fragment in lines[scan_id], (scan_id, lines[scan_id])
    assert report["prepared"] == ["good_obj", "good_ply"]
    for scan_id in report["prepared"]:
        with np.load(out / f"{scan_id}.npz", allow_pickle=False) as npz:
            for key in npz.files:
                npz[key]  # every array loads without pickles
    assert sorted(p.name for p in out.iterdir()) == ["good_obj.npz", "good_ply.npz", "index.json", "report.json"]
