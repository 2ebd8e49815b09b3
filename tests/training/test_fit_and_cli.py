"""Scan fitting lowers its losses; the train / sample / fit commands end to end on a toy cache."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh
import typer
from typer.testing import CliRunner

from pipeline.errors import UserError
from pipeline.model.fitting import FitConfig, fit_scan
from pipeline.model.ganhead import GANHead
from pipeline.model.head_model import load_head_model
from pipeline.model.sampling import CodeStatistics, mean_codes
from pipeline.training.dataset import FIT_KEYS, fit_target_from_arrays, load_prepared
from pipeline.training.toy_cache import build_toy_cache, tiny_preset


def test_fitting_lowers_its_losses(toy_cache, head):
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = GANHead(tiny_preset(), 2, head)
    before_weights = {k: v.clone() for k, v in model.state_dict().items()}
    target = fit_target_from_arrays(load_prepared(toy_cache / "toy000.npz", FIT_KEYS), model.frame)
    config = FitConfig(
        steps_geometry=10,
        steps_appearance=10,
        lr_codes=3e-2,
        near=160,
        uniform=20,
        surface=160,
        surface_pool=640,
        eval_points=640,
    )
    result = fit_scan(model, target, mean_codes(CodeStatistics.from_model(model)), config)
    assert result.after["occupancy"] < result.before["occupancy"]
    assert result.after["normal"] + result.after["color"] < result.before["normal"] + result.before["color"]
    assert [r["phase"] for r in result.history] == [1] * 10 + [2] * 10
    assert not torch.equal(result.codes.z_shape, torch.zeros_like(result.codes.z_shape))
    assert not torch.equal(result.betas[0], target.betas)  # β, θ, ψ were refined from the fit
    for k, v in model.state_dict().items():  # the networks stayed frozen
        assert torch.equal(v, before_weights[k]), k


def test_warm_roots_search_only_the_samples_seen_for_the_first_time(toy_cache, head, monkeypatch):
    """With warm roots a sample drawn again is refined from its last root: far fewer full searches, same fit."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = GANHead(tiny_preset(), 2, head)
    target = fit_target_from_arrays(load_prepared(toy_cache / "toy000.npz", FIT_KEYS), model.frame)
    searched: list[int] = []
    find_roots = model.deformer.find_roots

    def counting(x_d, *args, **kwargs):
        searched.append(int(x_d.shape[1]))
        return find_roots(x_d, *args, **kwargs)

    monkeypatch.setattr(model.deformer, "find_roots", counting)
    results = {}
    for warm in (False, True):
        searched.clear()
        config = FitConfig(
            steps_geometry=12, steps_appearance=2, lr_codes=3e-2, near=160, uniform=20, surface=160,
            surface_pool=640, eval_points=640, warm_roots=warm,
        )  # fmt: skip
        results[warm] = (fit_scan(model, target, mean_codes(CodeStatistics.from_model(model)), config), sum(searched))
    (cold, cold_points), (warm, warm_points) = results[False], results[True]
    drawn = 12 * (160 + 20)  # occupancy samples drawn in the geometry phase; the evaluations search the same in both
    assert cold_points - warm_points > 0.3 * drawn
    assert warm.after["occupancy"] < warm.before["occupancy"]
    assert abs(warm.after["occupancy"] - cold.after["occupancy"]) < 0.1 * cold.before["occupancy"]


def _app() -> typer.Typer:
    from pipeline.cli import sample, train

    root = typer.Typer()

    @root.callback()
    def _root() -> None:
        pass

    root.add_typer(train.app)
    root.add_typer(sample.app)
    return root


def test_sample_without_a_checkpoint_says_which_is_missing_and_how_to_make_one(tmp_path, monkeypatch):
    import pipeline.model.checkpoint as ckpt

    monkeypatch.setattr(ckpt, "EMBEDDED_CHECKPOINT", tmp_path / "none" / "ganhead_small.safetensors")
    runner = CliRunner()
    for args in (["sample", "--out", str(tmp_path / "s")], ["fit", str(tmp_path), "--out", str(tmp_path / "f")]):
        result = runner.invoke(_app(), args)
        assert isinstance(result.exception, UserError), result.output
        message = result.exception.message
        assert "ganhead_small.safetensors" in message and "ganhead train" in message and "\n" not in message


def test_train_sample_fit_commands_end_to_end(tmp_path):
    from pipeline.testing.tiny_head import tiny_head_model

    flame = tiny_head_model().save_npz(tmp_path / "tiny_head.npz")
    head = load_head_model(flame)  # file-backed: the cache records its sha256
    cache = build_toy_cache(tmp_path / "toy", head, n_scans=2, points=1000)
    run, runner, app = tmp_path / "run", CliRunner(), _app()
    common = ["--flame-model", str(flame), "--threads", "1"]
    for stage, steps in ((1, "2"), (2, "1")):
        args = ["train", "--data", str(cache), "--stage", str(stage), "--out", str(run), "--steps", steps]
        args += ["--batch-size", "1", "--broyden-steps", "4", "--lbs-jacobian", *common]
        if stage == 1:
            args += ["--refine-bases", "3"]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, (result.output, result.exception)
        assert (run / f"stage{stage}" / "losses.png").is_file()
    # stage 2 started from the refined bases by default
    assert (run / "stage1_bases" / "losses.csv").is_file()
    stage2_config = json.loads((run / "stage2" / "config.json").read_text())
    assert stage2_config["provenance"]["init"] == str(run / "stage1_bases" / "last.safetensors")
    checkpoint = str(run / "stage2" / "last.safetensors")

    out = tmp_path / "samples"
    args = ["sample", "--count", "2", "--seed", "5", "--out", str(out), "--checkpoint", checkpoint]
    result = runner.invoke(app, [*args, "--resolution", "20", "--sheet", str(out / "sheet.png"), *common])
    assert result.exit_code == 0, (result.output, result.exception)
    assert (out / "sheet.png").stat().st_size > 0
    listing = json.loads((out / "samples.json").read_text())
    assert [a["id"] for a in listing["avatars"]] == ["sample_s5_000", "sample_s5_001"]
    mesh = trimesh.load(out / "sample_s5_000" / "sample_s5_000.ply", process=False)
    assert len(mesh.faces) > 0 and np.asarray(mesh.visual.vertex_colors).shape == (len(mesh.vertices), 4)
    assert np.abs(mesh.vertices).max() < 0.5  # metres, a head-sized box

    args = ["sample", "--interpolate", "toy000", "toy001", "--steps", "3", "--out", str(tmp_path / "line")]
    result = runner.invoke(app, [*args, "--checkpoint", checkpoint, "--resolution", "16", *common])
    assert result.exit_code == 0, (result.output, result.exception)
    assert (tmp_path / "line" / "interp_002" / "interp_002.ply").is_file()

    args = ["fit", str(cache / "toy001.npz"), "--out", str(tmp_path / "fit"), "--checkpoint", checkpoint]
    result = runner.invoke(app, [*args, "--steps", "2", "--appearance-steps", "2", "--resolution", "16", *common])
    assert result.exit_code == 0, (result.output, result.exception)
    report = json.loads((tmp_path / "fit" / "toy001" / "toy001_fit.json").read_text())
    assert set(report["before"]) >= {"occupancy", "normal", "color"} and len(report["betas"]) == 100
    assert (tmp_path / "fit" / "toy001" / "toy001.ply").is_file()


@pytest.mark.parametrize("bad", ["missing.npz", "notes.txt"])
def test_fit_rejects_bad_scan_arguments(tmp_path, bad):
    from pipeline.cli.sample import _target

    if bad.endswith(".txt"):
        (tmp_path / bad).write_text("x")
    with pytest.raises(UserError):
        _target(tmp_path / bad, None, None, 100, 0)
