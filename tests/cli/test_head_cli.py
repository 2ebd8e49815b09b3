"""``ganhead head export|sheet`` on the embedded head model, as a user runs them."""

from __future__ import annotations

import numpy as np
import trimesh
from PIL import Image
from pxr import Usd, UsdGeom

from pipeline.cli import main
from pipeline.model.head_model import load_head_model


def _export(tmp_path, name, *args):
    out = tmp_path / name
    assert main(["head", "export", "--out", str(out), *args]) == 0
    return out


def test_jaw_export_differs_from_neutral_only_below_the_upper_lip(tmp_path):
    model = load_head_model()
    neutral = trimesh.load(_export(tmp_path, "n.ply"), process=False)
    jaw = trimesh.load(_export(tmp_path, "j.ply", "--jaw", "0.3"), process=False)
    assert len(neutral.vertices) == model.n_vertices and len(neutral.faces) == len(model.faces)
    moved = np.linalg.norm(np.asarray(jaw.vertices) - np.asarray(neutral.vertices), axis=1)
    lip_y = model.v_template[model.landmarks["upper_lip"], 1]
    above = model.v_template[:, 1] > lip_y + 0.002
    assert moved.max() > 0.005  # the chin drops by millimetres to centimetres
    assert moved[above].max() < 1e-4
    chin = model.landmarks["chin"]
    assert jaw.vertices[chin][1] < neutral.vertices[chin][1] - 0.005


def test_betas_seed_changes_the_identity_and_obj_usda_work(tmp_path):
    a = trimesh.load(_export(tmp_path, "a.obj", "--betas-seed", "1"), process=False)
    b = trimesh.load(_export(tmp_path, "b.obj", "--betas-seed", "2"), process=False)
    assert np.abs(np.asarray(a.vertices) - np.asarray(b.vertices)).max() > 0.002
    stage = Usd.Stage.Open(str(_export(tmp_path, "h.usda", "--expression-seed", "3")))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    mesh = UsdGeom.Mesh(stage.GetDefaultPrim().GetChild("Geom"))
    assert len(mesh.GetPointsAttr().Get()) == load_head_model().n_vertices


def test_bad_output_suffix_is_a_usage_error(tmp_path, capsys):
    assert main(["head", "export", "--out", str(tmp_path / "h.fbx")]) == 2
    assert "expected a .ply, .obj or .usda" in capsys.readouterr().err


def test_head_sheet_renders_distinct_heads(tmp_path):
    out = tmp_path / "sheet.png"
    assert main(["head", "sheet", "--out", str(out), "--count", "4", "--columns", "2", "--size", "96"]) == 0
    image = np.asarray(Image.open(out).convert("RGB")).astype(float)
    assert image.shape[0] > 2 * 96 and image.shape[1] >= 2 * 96
    assert image.std() > 10  # not a blank sheet
