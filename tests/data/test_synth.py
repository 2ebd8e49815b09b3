"""Synthetic scans: contract layout, closed meshes, hair where it belongs, colours, reproducibility."""

from __future__ import annotations

import csv
import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from pipeline.data.scans import iter_dataset, load_scan
from pipeline.data.synth import SynthSettings, build_scan, sample_scan_params, synth_dataset
from pipeline.data.synth.params import EXPRESSION_PRESETS, HAIR_FAMILIES, family_for_identity, sample_expression
from pipeline.data.synth.scan import build_bust, is_watertight
from pipeline.data.synth.sdf import evaluate_narrow_band, lattice_for_bounds, sdf_sphere
from pipeline.model.flame import FlameLayer
from pipeline.model.head_model import load_head_model
from pipeline.testing.tiny_head import tiny_head_model

RES = 56  # ~8 mm voxels: coarse, but closed, coloured and fast (about 0.5 s a scan)
FAMILIES = ("bob", "bald")  # identity 0 and 1 get one each (a permutation per cycle)


@pytest.fixture(scope="module")
def model():
    return load_head_model()


@pytest.fixture(scope="module")
def dataset(model, tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    report = synth_dataset(out, SynthSettings(2, 2, seed=3, resolution=RES, families=FAMILIES), model, workers=1)
    assert not report.failed, [r.error for r in report.failed]
    return out


def _digests(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def test_index_lists_every_scan_with_contract_files(dataset):
    with (dataset / "index.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["id"] for r in rows] == ["001_01", "001_02", "002_01", "002_02"]
    assert set(rows[0]) == {"id", "identity", "expression", "hair_family"}
    assert {r["hair_family"] for r in rows} == set(FAMILIES)
    assert rows[0]["expression"] == "neutral" and rows[1]["expression"] in EXPRESSION_PRESETS
    for r in rows:
        folder = dataset / r["id"]
        assert (folder / f"{r['id']}.ply").is_file()
        with np.load(folder / f"{r['id']}_flame.npz", allow_pickle=False) as npz:
            shapes = {k: (npz[k].shape, npz[k].dtype) for k in npz.files}
        f32 = np.dtype(np.float32)
        assert shapes == {
            "betas": ((100,), f32), "expression": ((50,), f32), "pose": ((15,), f32), "scale": ((), f32),
            "transl": ((3,), f32),
        }  # fmt: skip


def test_scans_are_watertight_coloured_and_read_by_the_ingest(dataset):
    loaded = list(iter_dataset(dataset))
    assert [x.skipped for x in loaded] == [None] * 4
    for item in loaded:
        mesh = trimesh.load(item.entry.mesh_path, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0.005  # m³: a bust
        colors = np.asarray(mesh.visual.vertex_colors)[:, :3]
        assert colors.std(axis=0).min() > 5  # not one flat colour: skin, hair, clothes, lips
        scan = item.scan
        assert scan.warnings == () and scan.vertex_colors is not None
        assert scan.flame is not None and scan.flame.scale == 1.0
        assert np.allclose(scan.vertices, mesh.vertices, atol=1e-6)  # scale 1, transl 0: already the model frame


def _top_above_scalp(model, scan_dir: Path) -> float:
    """Height (m) of the scan's surface above the posed head-top landmark, near that landmark."""
    sid = scan_dir.name
    mesh = trimesh.load(scan_dir / f"{sid}.ply", process=False)
    with np.load(scan_dir / f"{sid}_flame.npz") as npz:
        params = {k: torch.from_numpy(npz[k][None]) for k in ("betas", "expression", "pose")}
    with torch.no_grad():
        out = FlameLayer(model)(params["betas"], params["expression"], params["pose"])
    verts = out.vertices[0].numpy()
    top = verts[model.landmarks["head_top"]]
    up = out.transforms[0, 1, :3, 1].numpy()  # the head's own up axis (neck joint frame)
    v = np.asarray(mesh.vertices)
    rel = v - top
    along = rel @ up
    side = np.linalg.norm(rel - along[:, None] * up, axis=1)
    return float(along[side < 0.02].max())


def test_hair_volume_above_the_scalp_only_with_hair(model, dataset):
    voxel = 0.45 / RES
    bob = _top_above_scalp(model, dataset / "001_01")
    bald = _top_above_scalp(model, dataset / "002_01")
    assert bob > 0.008  # ≥ 1 cm of bob over the crown, far more than marching-cubes error
    assert abs(bald) < voxel  # the bald scalp is the head model's own surface


def test_same_seed_same_bytes_any_worker_count_other_seed_differs(model, dataset, tmp_path):
    again = tmp_path / "again"
    synth_dataset(again, SynthSettings(2, 2, seed=3, resolution=RES, families=FAMILIES), model, workers=2)
    assert _digests(again) == _digests(dataset)
    other = tmp_path / "other"
    synth_dataset(other, SynthSettings(1, 1, seed=4, resolution=RES, families=FAMILIES), model, workers=1)
    a, b = (p / "001_01" / "001_01.ply" for p in (dataset, other))
    assert a.read_bytes() != b.read_bytes()


def test_obj_format_has_a_texture_that_loads(model, tmp_path):
    out = tmp_path / "obj"
    settings = SynthSettings(1, 1, seed=5, resolution=40, fmt="obj", families=("short",), texture_size=128)
    synth_dataset(out, settings, model)
    folder = out / "001_01"
    assert {p.name for p in folder.iterdir()} == {
        "001_01.obj",
        "001_01.mtl",
        "001_01.png",
        "001_01_flame.npz",
        "001_01_parts.npz",
    }
    scan = load_scan(folder / "001_01.obj", folder / "001_01_flame.npz")
    assert scan.texture is not None and scan.texture.shape == (128, 128, 3) and scan.uvs is not None
    assert scan.texture.std() > 0.02
    assert is_watertight(scan.faces)  # positions are shared across UV seams


def test_hair_is_attached_to_the_head_not_the_world(model):
    """Rotating the neck moves the hair with it (the hair is evaluated in the neck joint's frame)."""
    params = sample_scan_params(model, 0, 0, 0, families=("ponytail",))
    turned = replace(params, pose=params.pose + np.array([0, 0, 0, 0, 0.6, 0] + [0] * 9, np.float32))
    bust_a, _, _, _, posed_a = build_bust(model, params)
    bust_b, _, _, _, posed_b = build_bust(model, turned)
    c, r = bust_a.hair.a.cranium_centre, bust_a.hair.a.cranium_radii
    axes = np.linspace(-0.04, 0.04, 9), np.linspace(-0.2, 0.08, 36), np.linspace(-0.22, 0.0, 28)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    rest = c + grid - [0, 0, r[2]]  # a box behind the head, in the head's rest frame

    def posed(transform: np.ndarray) -> np.ndarray:
        return rest @ transform[:3, :3].T + transform[:3, 3]

    p_a, p_b = posed(posed_a["transforms"][1]), posed(posed_b["transforms"][1])
    in_a = bust_a.hair(p_a, bust_a.head(p_a)) < -0.003
    assert in_a.sum() > 50  # the ponytail
    assert (bust_b.hair(p_b, bust_b.head(p_b))[in_a] < 0).all()  # follows the head
    assert (bust_b.hair(p_a[in_a], bust_b.head(p_a[in_a])) > 0).mean() > 0.5  # and left its old place


def test_expressions_use_arkit_units_and_families_cycle(model):
    rng = np.random.default_rng(0)
    names = list(EXPRESSION_PRESETS)
    jaw = names.index("jaw_open")
    name, arkit, psi, pose = sample_expression(rng, model, 1, jaw)
    assert name == "jaw_open" and pose[6] > 0.15 and arkit[model.arkit_names.index("jawOpen")] > 0.5
    wink = names.index("wink_left")
    _, arkit, psi, _ = sample_expression(rng, model, 1, wink)
    left, right = model.arkit_names.index("eyeBlinkLeft"), model.arkit_names.index("eyeBlinkRight")
    assert arkit[left] > 0.6 and arkit[right] < 0.2 and np.abs(psi).max() > 0.1  # asymmetric, through ψ
    assert {family_for_identity(9, i) for i in range(len(HAIR_FAMILIES))} == set(HAIR_FAMILIES)


def test_narrow_band_equals_full_evaluation_near_the_surface():
    lattice = lattice_for_bounds(np.full(3, -0.1), np.full(3, 0.1), 40)

    def fn(p: np.ndarray) -> np.ndarray:
        return np.minimum(sdf_sphere(p, np.zeros(3), 0.08), sdf_sphere(p, np.array([0.06, 0.0, 0.0]), 0.03))

    values, evaluated = evaluate_narrow_band(fn, lattice)
    full = fn(lattice.points(np.indices(lattice.shape).reshape(3, -1).T)).reshape(lattice.shape)
    near = np.abs(full) < 2 * lattice.voxel
    assert np.allclose(values[near], full[near], atol=1e-7)
    assert np.array_equal(values > 0, full > 0)
    assert evaluated < 0.6 * full.size


def test_tiny_model_without_landmarks_still_builds_closed_scans():
    model = tiny_head_model()
    for family in ("curly", "bald"):
        scan = build_scan(model, sample_scan_params(model, 0, 0, 1, families=(family,)), resolution=32)
        assert scan.watertight and len(scan.faces) > 1000 and scan.colors.dtype == np.uint8


def test_cli_synth_then_sheet(tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli.data import app

    out, png = tmp_path / "ds", tmp_path / "sheet.png"
    runner = CliRunner()
    args = ["synth", "--identities", "2", "--expressions", "1", "--out", str(out), "--resolution", "32"]
    result = runner.invoke(app, [*args, "--workers", "1", "--hair", "bun,curly"])
    assert result.exit_code == 0, result.output
    assert (out / "index.csv").read_text().count("\n") == 3
    result = runner.invoke(app, ["sheet", str(out), "--out", str(png), "--size", "64"])
    assert result.exit_code == 0, result.output
    from PIL import Image

    assert Image.open(png).size[0] > 128
