"""FLAME sequences, ARKit CSV import, the demo, and `ganhead animate` on an exported asset."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdSkel
from typer.testing import CliRunner

import exporters.usd  # noqa: F401  (registers the schema before any stage exists)
from exporters.usd import export_usd
from exporters.usd.skel_eval import usdskel_points
from pipeline.animation.arkit_csv import load_arkit_csv, read_arkit_csv
from pipeline.animation.demo import demo_sequence
from pipeline.animation.sequence import FlameSequence, load_sequence, save_sequence_npz
from pipeline.asset_names import ARKIT_NAMES
from pipeline.cli import animate as animate_cli
from pipeline.errors import UserError
from pipeline.testing.tools import blender_python
from pipeline.testing.toy_asset import toy_asset, toy_rig_maps

LIVE_LINK_HEADER = (
    ["Timecode", "BlendShapeCount"]
    + [n[0].upper() + n[1:] for n in ARKIT_NAMES]
    + ["HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll", "RightEyeYaw",
       "RightEyePitch", "RightEyeRoll"]
)  # fmt: skip


def write_live_link_csv(path: Path, jaw: list[float], head_yaw: float = 0.0, header=None) -> Path:
    """A Live Link Face style CSV: jawOpen follows ``jaw``, one row per frame at 60 fps."""
    header = header or LIVE_LINK_HEADER
    lines = [",".join(header)]
    for i, j in enumerate(jaw):
        cells = [f"12:00:{i // 60:02d}:{i % 60:02d}.000", "61"]
        cells += [f"{j:.4f}" if name == "jawOpen" else "0.0" for name in ARKIT_NAMES]
        cells += [f"{head_yaw:.4f}", "0.0", "0.0"] + ["0.0"] * 6
        lines.append(",".join(cells[: len(header)]))
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    return toy_asset(tmp_path_factory.mktemp("tex"), lod_subdivisions=(2,))


@pytest.fixture(scope="module")
def asset_file(asset, tmp_path_factory) -> Path:
    return export_usd(asset, tmp_path_factory.mktemp("asset") / "toy.usdc")


def _mouth_opening(stage: Usd.Stage, asset, frame: float) -> float:
    """Mean downward travel (metres) of the jaw-dominated front points at ``frame``."""
    lod = asset.lods[0]
    jaw_w = np.where(lod.joint_indices == 2, lod.joint_weights, 0.0).sum(axis=1)
    chin = (jaw_w > 0.3) & (lod.points[:, 2] > asset.skeleton.bind_transforms[2, 2, 3])
    points = usdskel_points(stage, frame)["/toy/Geom/Head"]
    return float(np.mean(lod.points[chin, 1] - points[chin, 1]))


def test_npz_and_json_sequences_load(tmp_path):
    rng = np.random.default_rng(0)
    seq = FlameSequence(rng.normal(0, 0.1, (5, 15)), rng.normal(0, 1, (5, 50)), 25.0)
    back = load_sequence(save_sequence_npz(seq, tmp_path / "s.npz"))
    np.testing.assert_array_equal(back.pose, seq.pose)
    assert back.fps == 25.0
    # DECA-style 6-d pose (global + jaw) and 100 expression columns
    np.savez(tmp_path / "deca.npz", pose=np.tile([0, 0, 0, 0.2, 0, 0], (3, 1)), exp=np.ones((3, 100)))
    deca = load_sequence(tmp_path / "deca.npz")
    assert deca.pose[0, 6] == pytest.approx(0.2) and deca.expression.shape == (3, 50) and deca.fps == 30.0
    # FLAME-style per-joint keys
    np.savez(
        tmp_path / "flame.npz", jaw_pose=np.full((4, 3), 0.1), leye_pose=np.zeros((4, 3)), expression=np.zeros((4, 10))
    )
    flame = load_sequence(tmp_path / "flame.npz")
    assert np.all(flame.pose[:, 6:9] == 0.1) and flame.n_frames == 4
    (tmp_path / "s.json").write_text(
        json.dumps({"fps": 12, "pose": seq.pose.tolist(), "expression": seq.expression[:, :20].tolist()})
    )
    js = load_sequence(tmp_path / "s.json")
    assert js.fps == 12 and np.all(js.expression[:, 20:] == 0)
    slow = seq.resampled(50.0)
    assert slow.n_frames == 9 and slow.fps == 50.0
    np.testing.assert_allclose(slow.expression[-1], seq.expression[-1])


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ({"pose": [[0.0] * 14]}, "field 'pose'"),
        ({"pose": [[0.0] * 15], "expression": [[0.0] * 50] * 2}, "field 'expression'"),
        ({"pose": [[0.0] * 15], "fps": -3}, "field 'fps'"),
        ({"pose": [["a"] * 15]}, "field 'pose'"),
        ({"expression": [[0.0] * 50]}, "no pose"),
    ],
)
def test_bad_sequence_files_name_file_and_field(tmp_path, content, needle):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(content))
    with pytest.raises(UserError) as err:
        load_sequence(path)
    assert str(path) in err.value.message and needle in err.value.message and "\n" not in err.value.message


def test_live_link_csv_maps_jaw_open_to_the_jaw_joint(tmp_path):
    jaw = [0.0, 0.25, 0.5, 1.0, 0.5]
    path = write_live_link_csv(tmp_path / "take.csv", jaw, head_yaw=0.2)
    track = read_arkit_csv(path)
    np.testing.assert_allclose(track.weights[:, ARKIT_NAMES.index("jawOpen")], jaw)
    seq = load_arkit_csv(path, toy_rig_maps())
    assert seq.fps == 60.0 and seq.n_frames == 5
    np.testing.assert_allclose(seq.pose[:, 6], 0.3 * np.array(jaw), atol=1e-7)  # toy: jawOpen = 0.3 rad
    np.testing.assert_allclose(seq.pose[:, 4], 0.2, atol=1e-9)  # head yaw → neck about +Y


def test_live_link_timecodes_give_the_frame_rate(tmp_path):
    path = write_live_link_csv(tmp_path / "long.csv", [0.1] * 150)  # 2.5 s at 60 fps
    assert read_arkit_csv(path).fps == 60.0


@pytest.mark.parametrize(
    ("header", "row", "needle"),
    [
        ("Timecode,JawOpen,MouthSmileLeftt", "00:00:00:00.000,0.5,0.1", "column 3 'MouthSmileLeftt'"),
        ("Timecode,JawOpen,EyeBlinkLeft", "00:00:00:00.000,abc,0.1", "column 'JawOpen': expected a number"),
        ("Timecode,JawOpen,EyeBlinkLeft", "00:00:00:00.000,1.7,0.1", "weight in [0, 1]"),
        ("Timecode,JawOpen,jawopen", "00:00:00:00.000,0.5,0.5", "duplicate column"),
        ("Timecode,HeadYaw", "00:00:00:00.000,0.1", "found none"),
        ("Timecode,JawOpen,EyeBlinkLeft", "00:00:00:00.000,0.5", "expected 3 cells"),
    ],
)
def test_bad_csv_gives_one_user_error_line(tmp_path, header, row, needle):
    bad = tmp_path / "bad.csv"
    bad.write_text(f"{header}\n{row}\n")
    with pytest.raises(UserError) as err:
        read_arkit_csv(bad)
    assert needle in err.value.message and str(bad) in err.value.message and "\n" not in err.value.message


def test_demo_has_speech_head_turn_blink_and_smile():
    maps = toy_rig_maps()
    seq = demo_sequence(maps, fps=30.0)
    assert seq.n_frames == 121 and seq.fps == 30.0
    jaw = seq.pose[:, 6]
    assert jaw.max() > 0.1 and np.sum(np.diff(np.sign(np.diff(jaw))) < 0) >= 6  # several syllables
    assert np.abs(seq.pose[:, 4]).max() > 0.2  # head turn on the neck
    assert seq.expression[:, 0].max() > 0.5  # the toy maps mouthSmileLeft to ψ_0


def test_animate_demo_and_csv_open_the_mouth(asset, asset_file, tmp_path):
    runner = CliRunner()
    out = tmp_path / "demo.usda"
    result = runner.invoke(animate_cli.app, [str(asset_file), "--flame", "demo", "--out", str(out), "--fps", "24"])
    assert result.exit_code == 0, result.output
    stage = Usd.Stage.Open(str(out))
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/toy/Skel/Anim"))
    assert anim and stage.GetTimeCodesPerSecond() == 24
    assert UsdSkel.BindingAPI(stage.GetPrimAtPath("/toy/Skel")).GetAnimationSourceRel().GetTargets()
    assert "references" in out.read_text() and "toy.usdc" in out.read_text()  # references, no copy
    frames = range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1, 4)
    assert max(_mouth_opening(stage, asset, f) for f in frames) > 0.002

    csv_path = write_live_link_csv(tmp_path / "take.csv", [0.0, 0.0, 1.0, 1.0])
    out_csv = tmp_path / "take.usdc"
    result = runner.invoke(animate_cli.app, [str(asset_file), "--flame", str(csv_path), "--out", str(out_csv)])
    assert result.exit_code == 0, result.output
    stage = Usd.Stage.Open(str(out_csv))
    assert stage.GetEndTimeCode() - stage.GetStartTimeCode() == 3
    assert _mouth_opening(stage, asset, 1) == pytest.approx(0.0, abs=1e-7)
    assert _mouth_opening(stage, asset, 4) > 0.002


def test_animate_bad_inputs_are_user_errors(asset_file, tmp_path):
    runner = CliRunner()
    bad_csv = tmp_path / "bad.csv"
    bad_csv.write_text("Timecode,JawOpen,Smile\n00:00:00:00.000,0.5,0.1\n")
    cases = [
        ([str(asset_file), "--flame", str(bad_csv), "--out", str(tmp_path / "o.usda")], "column 3 'Smile'"),
        ([str(tmp_path / "missing.usd"), "--flame", "demo", "--out", str(tmp_path / "o.usda")], "asset file not found"),
        ([str(asset_file), "--flame", "demo", "--out", str(tmp_path / "o.usdz")], "--out"),
        ([str(asset_file), "--flame", str(tmp_path / "x.bvh"), "--out", str(tmp_path / "o.usda")], "not found"),
    ]
    for args, needle in cases:
        result = runner.invoke(animate_cli.app, args)
        assert isinstance(result.exception, UserError), (args, result.output)
        assert needle in result.exception.message and "\n" not in result.exception.message
    assert not (tmp_path / "o.usda").exists()


def test_split_asset_refuses_expressions_beyond_its_scales(asset_file, tmp_path):
    seq = FlameSequence(np.zeros((2, 15)), np.full((2, 50), 5.0), 30.0)  # ψ = 5 > the default scale 3
    path = save_sequence_npz(seq, tmp_path / "strong.npz")
    result = CliRunner().invoke(
        animate_cli.app, [str(asset_file), "--flame", str(path), "--out", str(tmp_path / "o.usda")]
    )
    assert isinstance(result.exception, UserError)
    assert "frame 0" in result.exception.message and "scale" in result.exception.message


def test_animate_is_registered_on_the_ganhead_command():
    from pipeline.cli import app

    names = {c.name or c.callback.__name__ for c in app.registered_commands}
    names |= {
        c.name or c.callback.__name__
        for g in app.registered_groups
        for c in g.typer_instance.registered_commands
        if not g.name
    }
    assert "animate" in names, "register it in pipeline/cli/__init__.py: app.add_typer(animate.app)"


def test_blender_import_of_the_animate_file_plays_the_animation(asset, asset_file, tmp_path):
    csv_path = write_live_link_csv(tmp_path / "take.csv", [0.0, 0.5, 1.0, 0.5], head_yaw=0.1)
    out = tmp_path / "take.usda"
    result = CliRunner().invoke(animate_cli.app, [str(asset_file), "--flame", str(csv_path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    check = Path(__file__).resolve().parents[1] / "exporters" / "blender_check.py"
    run = subprocess.run(
        [str(blender_python()), str(check), str(out), "--frames", "0,1,2,3"],
        capture_output=True,
        text=True,
        timeout=300,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
    )
    lines = [line for line in run.stdout.splitlines() if line.startswith("BLENDER_CHECK_REPORT ")]
    assert run.returncode == 0 and lines, run.stderr[-2000:]
    report = json.loads(lines[-1].split(" ", 1)[1])
    assert [b["name"] for b in report["bones"]] == ["root", "neck", "jaw", "left_eye", "right_eye"]
    assert {a["owner"] for a in report["animation"]["actions"]} >= {"Skel"}
    assert all(len(m["images"]) == 2 and all(i["loaded"] for i in m["images"]) for m in report["materials"])
    stage = Usd.Stage.Open(str(out))
    for f in range(4):
        blender = np.asarray(report["frame_points"][str(f)])
        usd = usdskel_points(stage, stage.GetStartTimeCode() + f)["/toy/Geom/Head"]
        assert np.abs(blender - usd).max() < 1e-5
    assert _mouth_opening(stage, asset, stage.GetStartTimeCode() + 2) > 0.002
