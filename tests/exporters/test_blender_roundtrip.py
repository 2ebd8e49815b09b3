"""A real DCC client in CI: the exported USD imported into Blender 5.0.1 (bpy) behaves as rigged.

`blender_check.py` runs in Blender's own venv (bpy 5.0.1 pins numpy < 2): the python named by
``GANHEAD_BLENDER_PYTHON`` or ``.venv-blender/bin/python`` (made by ``bash .ci/setup_blender.sh``).
When it is missing the tests fail under ``CI=true`` and skip, saying why, elsewhere.

The asset comes from `build_asset`, the one function to swap for the real head.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from exporters.gltf import export_glb
from exporters.textures import write_image
from exporters.usd import export_usd
from exporters.usd.blendshape_split import export_shapes, split_scales
from pipeline.animation.sequence import FlameSequence
from pipeline.asset import JOINT_NAMES, JOINT_PARENTS, AvatarAsset, split_parts
from pipeline.geometry.skinning import skin_lod
from pipeline.head_asset import head_asset
from pipeline.model.head_model import load_head_model
from pipeline.testing.tools import blender_python

REPO = Path(__file__).resolve().parents[2]
CHECK_SCRIPT = Path(__file__).with_name("blender_check.py")
MARKER = "BLENDER_CHECK_REPORT "
JAW_ANGLE = 0.3  # radians


def build_asset(folder: Path) -> AvatarAsset:
    """The asset under test: the embedded MakeHuman head with a random identity, two LODs.

    Head mode bakes flat normal maps, which the exporters leave out; this asset gets a rippled
    one (raw PNG) so the normal-map path through Blender is tested too.
    """
    asset = head_asset(load_head_model(), folder / "textures", betas_seed=1, lod_face_budgets=[2000], texture_size=64)
    v = np.linspace(0.0, 2.0 * np.pi, 64)
    ripple = np.stack(np.broadcast_arrays(0.5 + 0.1 * np.sin(v)[None, :], np.full((64, 1), 0.5), 0.98), axis=-1)
    for lod in asset.lods:
        lod.textures["normal"] = write_image(ripple, folder / "textures" / f"{lod.name}_ripple.png", color_space="raw")
    return asset


def demo_sequence(n_frames: int = 10) -> FlameSequence:
    """Jaw opening, a head turn and signed expressions (ψ_0 down to -4)."""
    s = np.linspace(0.0, 1.0, n_frames)
    pose = np.zeros((n_frames, 15))
    pose[:, 4] = 0.4 * np.sin(np.pi * s)  # neck turns about Y
    pose[:, 6] = 0.3 * np.sin(np.pi * s)  # jaw opens about X
    expression = np.zeros((n_frames, 50))
    expression[:, 0] = np.linspace(-4.0, 2.0, n_frames)
    expression[:, 2] = 1.5 * np.sin(2 * np.pi * s)
    return FlameSequence(pose, expression, 24.0)


def run_blender_check(usd: Path, *extra: str) -> dict:
    python = blender_python()
    run = subprocess.run(
        [str(python), str(CHECK_SCRIPT), str(usd), "--jaw-angle", str(JAW_ANGLE), *extra],
        capture_output=True,
        text=True,
        timeout=300,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
    )
    lines = [line for line in run.stdout.splitlines() if line.startswith(MARKER)]
    assert run.returncode == 0 and lines, f"blender_check failed ({run.returncode}):\n{run.stderr[-3000:]}"
    return json.loads(lines[-1][len(MARKER) :])


@pytest.fixture(scope="module")
def static_import(tmp_path_factory) -> tuple[AvatarAsset, dict]:
    folder = tmp_path_factory.mktemp("blender")
    asset = build_asset(folder)
    usd = export_usd(asset, folder / "out" / f"{asset.asset_id}.usdc", blendshape_weights="split")
    return asset, run_blender_check(usd)


def test_blender_sees_the_five_bones_and_their_vertex_groups(static_import):
    _asset, report = static_import
    bones = {b["name"]: b["parent"] for b in report["bones"]}
    expected = {n: (JOINT_NAMES[p] if p >= 0 else None) for n, p in zip(JOINT_NAMES, JOINT_PARENTS, strict=True)}
    assert bones == expected
    groups = {g for part in report["parts"].values() for g in part["vertex_groups"]}
    assert groups == set(JOINT_NAMES)
    assert report["armature_modifier"], "the mesh is deformed by the imported armature"


def skin_part(asset: AvatarAsset):
    """The skin part of lod0 (what Blender imports as the ``Head`` object)."""
    return next(p for p in split_parts(asset.lods[0]) if p.part == "skin")


def test_every_part_is_its_own_object_and_the_eyes_turn_with_their_joint(static_import):
    asset, report = static_import
    parts = report["parts"]
    assert set(parts) == {"Head", "LeftEye", "RightEye"}
    assert parts["Head"]["materials"] == ["Skin"] and parts["LeftEye"]["materials"] == ["Eyes"]
    assert sum(p["n_faces"] for p in parts.values()) == asset.lods[0].n_faces
    eyes = report["eye_test"]
    assert eyes["LeftEye"] > 0.002  # a 0.3 rad turn swings the eyeball's front by millimetres
    assert eyes["RightEye"] < 1e-6 and eyes["Head"] < 1e-6


def test_every_blendshape_is_a_shape_key_with_a_unit_slider(static_import):
    asset, report = static_import
    lod = skin_part(asset).mesh
    expected = [name for shape in lod.blendshapes for name in split_names(shape)]
    keys = [k for k in report["shape_keys"] if k["name"] != report["basis"]]
    assert [k["name"] for k in keys] == expected
    # split mode: every weight the file plays lies in Blender's default [0, 1] slider range
    assert all((k["slider_min"], k["slider_max"]) == (0.0, 1.0) for k in keys)
    assert report["n_vertices"] == lod.n_points and report["n_faces"] == lod.n_faces


def test_both_textures_load_with_the_right_colour_spaces(static_import):
    _asset, report = static_import
    (material,) = report["materials"]
    images = {img["role"]: img for img in material["images"]}
    assert set(images) == {"base_color", "normal"}
    assert images["base_color"]["colorspace"] == "sRGB"
    assert images["normal"]["colorspace"] == "Non-Color"
    for img in images.values():
        assert img["loaded"] and img["size"] == [64, 64], img
        assert Path(img["file"]).is_file()


def test_rotating_the_jaw_moves_the_mouth_and_nothing_far_away(static_import):
    _asset, report = static_import
    jaw = report["jaw_test"]
    assert jaw["n_dominant"] > 0 and jaw["n_free"] > 0
    # mouth vertices travel millimetres to centimetres for a 0.3 rad jaw rotation
    assert 0.002 < jaw["dominant_max_m"] < 0.1
    assert jaw["dominant_mean_m"] > 0.001
    assert jaw["free_max_m"] < 1e-6


def test_animated_usd_plays_in_blender_as_the_reference_deformation(tmp_path):
    """Frame range and actions arrive, and Blender's evaluated mesh matches the pipeline's own LBS."""
    asset = build_asset(tmp_path)
    sequence = demo_sequence()
    usd = export_usd(asset, tmp_path / "anim" / f"{asset.asset_id}.usdc", animation=sequence, min_offset=0.0)
    frames = [0, 4, 9]
    report = run_blender_check(usd, "--frames", ",".join(map(str, frames)))
    anim = report["animation"]
    assert anim is not None, "the armature and shape keys carry actions"
    assert anim["frame_end"] - anim["frame_start"] == sequence.n_frames - 1
    assert anim["fps"] == pytest.approx(sequence.fps)
    assert {a["owner"] for a in anim["actions"]} >= {"Skel"}
    assert all(a["fcurves"] > 0 for a in anim["actions"])
    worst = reference_deviation(report, asset, sequence, frames)
    assert worst < 1e-5, f"Blender deviates from the reference LBS by {worst * 1000:.4f} mm"


def reference_deviation(report: dict, asset: AvatarAsset, sequence: FlameSequence, frames: list[int]) -> float:
    """Largest distance (m) between Blender's evaluated points and the pipeline's own LBS."""
    lod = asset.lods[0]
    skin = skin_part(asset).source_points  # Blender's Head object is the skin part
    rest = np.asarray(report["rest_points"])
    dist = np.linalg.norm(rest[:, None, :] - lod.points[skin][None].astype(np.float64), axis=2)
    nearest = np.argmin(dist, axis=1)
    src = skin[nearest]  # Blender vertex -> asset point (glTF splits seams)
    assert dist[np.arange(len(rest)), nearest].max() < 1e-6
    worst = 0.0
    for f in frames:
        got = np.asarray(report["frame_points"][str(f)])
        expected = skin_lod(lod, asset.skeleton, sequence.theta(f), sequence.expression[f])[src]
        worst = max(worst, float(np.abs(got - expected).max()))
    return worst


def test_glb_imports_into_blender_rigged_and_playing_the_reference_deformation(tmp_path):
    """The engine deliverable through a real glTF client (Blender's Khronos importer)."""
    asset = build_asset(tmp_path)
    sequence = demo_sequence()
    glb = export_glb(asset, tmp_path / "glb" / f"{asset.asset_id}.glb", animation=sequence, min_offset=0.0)
    frames = [0, 4, 9]
    report = run_blender_check(glb, "--frames", ",".join(map(str, frames)))
    assert {b["name"] for b in report["bones"]} == set(JOINT_NAMES)
    assert {g for part in report["parts"].values() for g in part["vertex_groups"]} == set(JOINT_NAMES)
    keys = [k["name"] for k in report["shape_keys"] if k["name"] != report["basis"]]
    lod = skin_part(asset).mesh
    assert keys == [n for s in lod.blendshapes for n in split_names(s)]
    assert set(report["parts"]) == {"Head", "LeftEye", "RightEye"}
    assert report["eye_test"]["LeftEye"] > 0.002 and report["eye_test"]["Head"] < 1e-6
    (material,) = report["materials"]
    spaces = {img["role"]: img["colorspace"] for img in material["images"] if img["loaded"]}
    assert spaces == {"base_color": "sRGB", "normal": "Non-Color"}
    assert report["jaw_test"]["dominant_max_m"] > 0.002 and report["jaw_test"]["free_max_m"] < 1e-6
    worst = reference_deviation(report, asset, sequence, frames)
    assert worst < 1e-5, f"Blender's glTF import deviates from the reference LBS by {worst * 1000:.4f} mm"


def test_quantized_glb_imports_into_blender_with_the_same_rig(tmp_path):
    """KHR_mesh_quantization (int16 morph targets) through Blender's importer: same shape keys, same motion.

    This is what ``export.gltf_quantize`` defaults on for: each of the 224 targets may be off by
    half a step (0.015 mm) per component, so the animated points stay within a few hundredths of a mm.
    """
    asset = build_asset(tmp_path)
    sequence = demo_sequence()
    glb = export_glb(asset, tmp_path / "q" / f"{asset.asset_id}.glb", animation=sequence, min_offset=0.0, quantize=True)
    frames = [0, 4, 9]
    report = run_blender_check(glb, "--frames", ",".join(map(str, frames)))
    keys = [k["name"] for k in report["shape_keys"] if k["name"] != report["basis"]]
    assert keys == [n for s in skin_part(asset).mesh.blendshapes for n in split_names(s)]
    assert report["jaw_test"]["dominant_max_m"] > 0.002
    worst = reference_deviation(report, asset, sequence, frames)
    assert worst < 1e-4, f"the quantised glb deviates from the reference LBS by {worst * 1000:.4f} mm in Blender"


def split_names(shape) -> list[str]:
    """The names a blendshape gets in split mode (a diagonal pose entry has no reachable ``_pos`` half)."""
    return [s.name for s in export_shapes([shape], "split", split_scales([shape]))]
