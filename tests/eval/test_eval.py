"""``ganhead eval fit|generate`` end to end on tiny synthetic scans and a tiny untrained checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import torch
import trimesh
import typer
from PIL import Image
from typer.testing import CliRunner

from pipeline.errors import UserError

SCHEMA = Path(__file__).resolve().parents[2] / "schemas" / "eval_report.schema.json"
TINY_FIT = ["--points", "4000", "--flame-iterations", "20", "--steps", "2", "--appearance-steps", "2",
            "--fit-points", "800", "--fit-batch", "160", "--resolution", "24", "--picture-size", "96"]  # fmt: skip


@pytest.fixture(autouse=True)
def one_thread():
    """Small tensors on shared cores: one torch thread is faster (and results do not depend on it)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def head():
    from pipeline.model.head_model import load_head_model

    return load_head_model()


@pytest.fixture(scope="module")
def scans(tmp_path_factory, head) -> Path:
    """Two tiny synthetic scans; the second rewritten in centimetres, shifted, and without parameters."""
    from pipeline.data.synth.dataset import SynthSettings, synth_dataset

    root = tmp_path_factory.mktemp("scans")
    synth_dataset(root, SynthSettings(identities=2, expressions=1, seed=5, resolution=40), head)
    second = root / "002_01"
    mesh = trimesh.load(second / "002_01.ply", process=False)
    mesh.vertices = np.asarray(mesh.vertices) * 100.0 + [3.0, -20.0, 7.0]
    mesh.export(second / "002_01.ply")
    (second / "002_01_flame.npz").unlink()
    return root


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, head) -> Path:
    """A tiny untrained GANHead checkpoint for the embedded head model."""
    from pipeline.model.ganhead import GANHead
    from pipeline.training.checkpoint import head_model_digest, save_checkpoint
    from pipeline.training.toy_cache import tiny_preset

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = GANHead(tiny_preset(), 2, head)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    return save_checkpoint(path, model, head_model_sha256=head_model_digest(head))


def _app() -> typer.Typer:
    from pipeline.cli import eval as eval_cli

    root = typer.Typer()

    @root.callback()
    def _root() -> None:
        pass

    root.add_typer(eval_cli.app, name="eval")
    return root


def _validate(doc: dict) -> None:
    validator = jsonschema.Draft202012Validator(json.loads(SCHEMA.read_text(encoding="utf-8")))
    errors = [f"{e.json_path}: {e.message}" for e in validator.iter_errors(doc)]
    assert not errors, errors[:5]


def test_eval_fit_writes_a_valid_report_table_pictures_and_plys(tmp_path, scans, checkpoint):
    out = tmp_path / "report"
    args = ["eval", "fit", "--scans", str(scans), "--out", str(out), "--checkpoint", str(checkpoint), *TINY_FIT]
    result = CliRunner().invoke(_app(), args)
    assert result.exit_code == 0, (result.output, result.exception)
    doc = json.loads((out / "report.json").read_text(encoding="utf-8"))
    _validate(doc)
    assert [s["id"] for s in doc["scans"]] == ["001_01", "002_01"]
    assert doc["mean"]["scans"] == 2 and doc["checkpoint"]["path"] == str(checkpoint)
    for rec in doc["scans"]:
        for region in ("full", "face"):
            for method in ("flame", "ganhead", "ganhead_raw", "ganhead_t"):
                m = rec[region][method]
                assert set(m) == {"chamfer_x100", "fscore_005", "fscore_001", "color"}
                assert m["chamfer_x100"] > 0 and 0 <= m["fscore_005"] <= 100 and 0 <= m["color"] <= 1
            # the model's surface measured with two colourings: the scan's albedo and T's (the paper's)
            scan_albedo, model_colour = rec[region]["ganhead_raw"], rec[region]["ganhead_t"]
            assert scan_albedo["chamfer_x100"] == model_colour["chamfer_x100"]
        # where the fitted surface lies within 4 mm of the scan it takes the scan's own colours (a
        # 2-step fit of a tiny model at 24³ reaches a few % of its vertices), closer than T's
        assert 0.0 < rec["fits"]["ganhead_raw"]["scan_albedo_fraction"] <= 1.0
        assert rec["full"]["ganhead_raw"]["color"] < rec["full"]["ganhead_t"]["color"]
        # fit mode's asset is the model's surface laid onto the scan: it moved, and it is closer
        wrap = rec["fits"]["ganhead"]["wrap"]
        assert rec["fits"]["ganhead"]["surface"] == "scan" and wrap["moved_fraction"] > 0.0
        assert rec["full"]["ganhead"]["chamfer_x100"] < rec["full"]["ganhead_raw"]["chamfer_x100"]
        assert rec["fits"]["ganhead"]["scan_albedo_fraction"] > rec["fits"]["ganhead_raw"]["scan_albedo_fraction"]
        # the FLAME-layout fit lands on the scan's face even with 20 steps: frames and units agree
        assert rec["face"]["flame"]["fscore_005"] > 80.0
        assert rec["face"]["flame"]["chamfer_x100"] < rec["full"]["flame"]["chamfer_x100"]
        d = rec["details"]["flame"]["full"]
        assert -0.5 + 0.02 <= d["crop_y"] < 0  # 0.02 above the bust cut, recorded in both frames
        assert d["crop_y_input"] == pytest.approx(d["crop_y"] * d["scale"] + d["centre"][1], abs=1e-5)
        assert rec["face_region"]["scan_vertices"] > 0
    table = (out / "table.md").read_text(encoding="utf-8")
    assert "| FLAME-layout head model (fit alone) |" in table
    assert "| GANHead (eq. 16 fit), wrapped onto the scan, scan albedo (fit mode's asset) |" in table
    assert "| 002_01 | ganhead_raw |" in table
    assert "Full: Chamfer ×10² ↓" in table and "Face: F@0.05 ↑" in table and "| 002_01 | ganhead |" in table
    for scan_id, unit in (("001_01", 1.0), ("002_01", 100.0)):
        with Image.open(out / scan_id / "compare.png") as img:
            assert img.size[0] > 4 * 96 and img.size[1] > 2 * 96
        raw = np.asarray(trimesh.load(scans / scan_id / f"{scan_id}.ply", process=False).vertices)
        for name in ("flame_fit.ply", "ganhead_fit.ply", "ganhead_raw_fit.ply", "ganhead_t_fit.ply"):
            fitted = trimesh.load(out / scan_id / name, process=False)
            assert len(fitted.vertices) and fitted.visual.vertex_colors.shape[0] == len(fitted.vertices)
        # the FLAME fit is written in the scan file's frame and units: it lies on the raw scan
        flame = np.asarray(trimesh.load(out / scan_id / "flame_fit.ply", process=False).vertices)
        dist = np.median(trimesh.proximity.ProximityQuery(trimesh.Trimesh(raw, process=False)).vertex(flame)[0])
        assert dist < 0.01 * unit, (scan_id, dist)
    assert "001_01:" in result.output and "ganhead eval fit" in result.output


def test_eval_fit_without_a_checkpoint_names_it_and_offers_flame_only(tmp_path, scans, monkeypatch):
    import pipeline.model.checkpoint as ckpt

    missing = tmp_path / "none" / "ganhead_small.safetensors"
    monkeypatch.setattr(ckpt, "EMBEDDED_CHECKPOINT", missing)
    runner = CliRunner()
    for extra in ([], ["--checkpoint", str(tmp_path / "nope.safetensors")]):
        result = runner.invoke(_app(), ["eval", "fit", "--scans", str(scans), "--out", str(tmp_path / "r"), *extra])
        assert isinstance(result.exception, UserError), result.output
        message = result.exception.message
        assert "\n" not in message and "--flame-only" in message and "GANHead column" in message
        assert (missing.name if not extra else "nope.safetensors") in message
    assert not (tmp_path / "r").exists()  # nothing was started
    result = runner.invoke(_app(), ["eval", "generate", "--out", str(tmp_path / "g")])
    assert isinstance(result.exception, UserError) and missing.name in result.exception.message


def test_eval_fit_flame_only_runs_the_flame_column_alone(tmp_path, scans, monkeypatch):
    import pipeline.model.checkpoint as ckpt

    monkeypatch.setattr(ckpt, "EMBEDDED_CHECKPOINT", tmp_path / "none.safetensors")
    out = tmp_path / "flame"
    args = ["eval", "fit", "--scans", str(scans), "--out", str(out), "--flame-only", "--limit", "1", *TINY_FIT]
    result = CliRunner().invoke(_app(), args)
    assert result.exit_code == 0, (result.output, result.exception)
    doc = json.loads((out / "report.json").read_text(encoding="utf-8"))
    _validate(doc)
    assert doc["checkpoint"] is None and len(doc["scans"]) == 1
    rec = doc["scans"][0]
    assert rec["full"]["ganhead"] is None and rec["face"]["ganhead"] is None and rec["full"]["flame"] is not None
    assert doc["mean"]["full"]["ganhead"] is None
    assert (out / "001_01" / "flame_fit.ply").is_file() and not (out / "001_01" / "ganhead_fit.ply").exists()
    assert "n/a" in (out / "table.md").read_text(encoding="utf-8")


def test_eval_generate_reports_diversity_coverage_and_animation(tmp_path, scans, checkpoint):
    out = tmp_path / "gen"
    args = ["eval", "generate", "--count", "2", "--heldout", str(scans), "--out", str(out), "--checkpoint",
            str(checkpoint), "--points", "2000", "--resolution", "24", "--picture-size", "64"]  # fmt: skip
    result = CliRunner().invoke(_app(), args)
    assert result.exit_code == 0, (result.output, result.exception)
    doc = json.loads((out / "generate.json").read_text(encoding="utf-8"))
    assert [s["id"] for s in doc["samples"]] == ["sample_s0_000", "sample_s0_001"]
    assert doc["diversity"]["pairs"] == 1 and doc["diversity"]["chamfer_x100"]["mean"] >= 0
    assert doc["diversity"]["heldout_reference"]["pairs"] == 1
    cover = doc["coverage"]
    assert [r["id"] for r in cover["scans"]] == ["001_01", "002_01"]
    assert cover["scans"][0]["posed"] is True and cover["scans"][1]["posed"] is False  # the cm scan has no params
    anim = doc["animation"]
    assert anim["template"]["opening_mm"] > 10.0  # the head model's own jaw opens its mouth
    assert anim["template"]["scalp_mm"] < 0.2 * anim["template"]["face_mm"]  # and its expressions spare the scalp
    assert len(anim["samples"]) == 2 and all("passed" in r["mouth"] for r in anim["samples"])
    md = (out / "generate.md").read_text(encoding="utf-8")
    assert "Diversity" in md and "Coverage" in md and "| sample_s0_001 |" in md
    assert (out / "samples.png").is_file()


def test_face_region_transfer_and_fitted_colours(head):
    from pipeline.eval.fit_eval import error_colors, face_mask_from_fit, fitted_vertex_colors

    v = head.v_template.astype(np.float64)
    mask = face_mask_from_fit(v + [0.0, 0.0, 0.002], v, head, gate=0.01)
    np.testing.assert_array_equal(mask, head.face_mask | (head.part_ids != 0))
    assert not face_mask_from_fit(v + [0.0, 0.3, 0.0], v, head, gate=0.01).any()  # beyond the gate: never face
    verts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    pts = np.array([[0.1, 0, 0], [-0.1, 0, 0], [0.9, 0, 0]])
    cols = np.array([[1.0, 0, 0], [0.0, 0, 1], [0, 1.0, 0]])
    out = fitted_vertex_colors(verts, pts, cols)
    np.testing.assert_array_equal(out, [[128, 0, 128], [0, 255, 0], [0, 255, 0]])
    ramp = error_colors(np.array([0.0, 0.05, 1.0, np.nan]), valid=np.array([True, True, True, False]))
    assert ramp[0, 2] > ramp[0, 0] and ramp[1, 0] > ramp[1, 2] and (ramp[1] == ramp[2]).all() and ramp[3, 0] == 140


def test_animation_regions_on_the_template_are_its_face_and_scalp(head):
    from pipeline.eval.generate_eval import avatar_regions, template_regions

    regions = template_regions(head)
    face, hair = avatar_regions(regions.vertices, regions)
    np.testing.assert_array_equal(face, regions.face)
    np.testing.assert_array_equal(hair, regions.scalp)
    assert regions.face.sum() > 1000 and regions.scalp.sum() > 50 and not (face & hair).any()
    # a hair shell floating 2 cm above the cranium counts as hair, never as face
    above = regions.vertices[regions.scalp] + [0.0, 0.02, 0.0]
    face2, hair2 = avatar_regions(above, regions)
    assert hair2.all() and not face2.any()
