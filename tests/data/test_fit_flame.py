"""FLAME-layout fitting recovers the known parameters of synthetic scans and writes the contract's files."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pipeline.data.fit_flame import (
    REPORT_NAME,
    face_vertex_error_mm,
    fit_dataset,
    fit_points,
    sample_surface,
    umeyama,
)
from pipeline.data.synth import SynthSettings, build_scan, sample_scan_params, synth_dataset
from pipeline.data.synth.scan import flame_arrays
from pipeline.model.head_model import load_head_model


@pytest.fixture(scope="module")
def model():
    return load_head_model()


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    angle = 0.4
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    dst = 1.3 * src @ rot.T + [0.1, -0.2, 0.3]
    s, r, t = umeyama(src, dst)
    assert s == pytest.approx(1.3) and np.allclose(r, rot) and np.allclose(t, [0.1, -0.2, 0.3])


def test_fit_recovers_known_parameters_of_a_synthetic_scan(model):
    """Face-vertex error < 2.5 mm on a shifted scan with hair, an expression and a turned neck.

    Tolerance: at 96³ (≈ 4.7 mm voxels) the marching-cubes surface is within ~0.05 mm of the
    model's, so what remains is the fit itself: 1.3 mm here with 200 steps (1.1 mm with the default
    400; bench_fit_flame: 0.9-1.5 mm on 128³ scans). 2.5 mm leaves room for other BLAS/torch builds
    without letting a wrong local minimum (≥ 5 mm, as seen before bangs were treated as hair) pass.
    """
    params = sample_scan_params(model, 11, 0, 2, families=("side_part",))
    scan = build_scan(model, params, resolution=96)
    shift = np.array([0.02, -0.015, 0.01])
    pts, nrm = sample_surface(scan.vertices.astype(np.float64) + shift, scan.faces, count=20_000)
    fit = fit_points(model, pts, nrm, iterations=200)
    truth = dict(flame_arrays(params), transl=shift.astype(np.float32))
    got = {"betas": fit.betas, "expression": fit.expression, "pose": fit.pose, "scale": fit.scale, "transl": fit.transl}
    assert face_vertex_error_mm(model, truth, got) < 2.5
    assert abs(fit.scale - 1.0) < 0.04
    assert fit.face_mm < 1.5  # the scan's face surface lies on the fitted model


def test_fit_dataset_writes_params_and_report_and_skips_bad_scans(model, tmp_path):
    root = tmp_path / "ds"
    synth_dataset(root, SynthSettings(1, 1, seed=2, resolution=48, families=("bald",)), model)
    (root / "001_01" / "001_01_flame.npz").unlink()
    bad = root / "bad_1"
    bad.mkdir()
    (bad / "bad_1.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")  # a face indexing a missing vertex
    shutil.copy(root / "index.csv", tmp_path / "index.csv")
    (root / "index.csv").write_text((tmp_path / "index.csv").read_text() + "bad_1,,,\n")
    report = fit_dataset(root, model, iterations=20)
    assert [r.status for r in report.records] == ["fitted", "skipped"]
    assert "bad_1" in report.records[1].reason
    with np.load(root / "001_01" / "001_01_flame.npz", allow_pickle=False) as npz:
        assert {k: npz[k].shape for k in npz.files} == {
            "betas": (100,), "expression": (50,), "pose": (15,), "scale": (), "transl": (3,)
        }  # fmt: skip
    doc = json.loads((root / REPORT_NAME).read_text())
    first = doc["scans"][0]
    assert first["id"] == "001_01" and first["iterations"] == 20 and first["face_mm"] > 0 and first["seconds"] > 0
    again = fit_dataset(root, model, iterations=20)
    assert again.records[0].status == "kept"  # it has parameters now; --refit would redo it
