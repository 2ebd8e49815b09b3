"""What keeps a delivered avatar small: blendshape sets per LOD and format, pose correctives that
move something, and a JPEG albedo, each checked on exported files as a consumer reads them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pxr import Usd, UsdShade, UsdSkel

import exporters.usd  # noqa: F401  (registers the schema before any stage exists)
from exporters.gltf import export_glb
from exporters.shape_sets import ShapeSets, pose_peak
from exporters.sizes import usd_lod_bytes
from exporters.usd import export_usd
from pipeline.asset import BlendShape
from pipeline.testing.toy_asset import toy_asset
from pipeline.validation.glb import read_glb
from pipeline.validation.runner import validate_paths


def _with_pose_shapes(asset, big_m: float, small_m: float):
    """The toy asset with one pose corrective that moves 10 mm and one that moves 0.2 mm, on every LOD."""
    lods = []
    for lod in asset.lods:
        idx = np.arange(lod.n_points, dtype=np.int32)
        big = np.tile(np.array([0.0, big_m, 0.0], np.float32), (lod.n_points, 1))
        small = np.tile(np.array([small_m, 0.0, 0.0], np.float32), (lod.n_points, 1))
        shapes = [s for s in lod.blendshapes if s.group != "pose"]
        shapes += [BlendShape("pose_14", big, idx, "pose"), BlendShape("pose_01", small, idx, "pose")]
        lods.append(dataclasses.replace(lod, blendshapes=shapes))
    return dataclasses.replace(asset, lods=lods)


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    return _with_pose_shapes(toy_asset(tmp_path_factory.mktemp("tex"), lod_subdivisions=(3, 2)), 0.01, 0.0002)


def _usd_shapes(stage: Usd.Stage, lod: str) -> list[str]:
    stage.SetEditTarget(stage.GetSessionLayer())  # the file itself stays as written
    root = stage.GetPrimAtPath("/toy")
    root.GetVariantSets().GetVariantSet("LOD").SetVariantSelection(lod)
    names: list[str] = []
    for prim in Usd.PrimRange(root):
        attr = UsdSkel.BindingAPI(prim).GetBlendShapesAttr()
        if attr and attr.HasAuthoredValue():
            names += list(attr.Get())
    return names


def test_pose_peak_is_the_largest_offset_at_full_reach():
    idx = np.arange(2, dtype=np.int32)
    off = np.array([[0.0, 0.003, 0.0], [0.004, 0.0, 0.0]], np.float32)
    assert pose_peak(BlendShape("pose_01", off, idx, "pose")) == pytest.approx(0.004)  # off-diagonal: |R_ij| <= 1
    assert pose_peak(BlendShape("pose_00", off, idx, "pose")) == pytest.approx(0.008)  # diagonal: R_ii - 1 >= -2


def test_usd_sets_stop_at_their_lod_and_small_pose_correctives_are_left_out(asset, tmp_path):
    sets = ShapeSets({"expression": 1, "pose": 2, "arkit": 0}, pose_min_peak=0.001)
    path = export_usd(asset, tmp_path / "toy.usda", shape_sets=sets)
    stage = Usd.Stage.Open(str(path))
    lod0, lod1 = _usd_shapes(stage, "lod0"), _usd_shapes(stage, "lod1")
    assert {n for n in lod0 if n.startswith("exp_")} and not any(n.startswith("exp_") for n in lod1)
    assert "jawOpen" not in lod0 + lod1  # ARKit: on no LOD
    for names in (lod0, lod1):  # the 10 mm corrective stays on both LODs, the 0.2 mm one is gone
        assert {"pose_14_pos", "pose_14_neg"} <= set(names) and not any(n.startswith("pose_01") for n in names)
    report = validate_paths([path])
    assert report.passed, [i.identifier for i in report.issues]


def test_glb_sets_follow_their_own_setting_and_say_so(asset, tmp_path):
    sets = ShapeSets({"expression": 0, "pose": 0, "arkit": 1})
    lod0 = export_glb(asset, tmp_path / "toy.glb", lod="lod0", shape_sets=sets, quantize=True)
    lod1 = export_glb(asset, tmp_path / "toy_lod1.glb", lod="lod1", shape_sets=sets, quantize=True)
    names0 = [n for m in read_glb(lod0).json["meshes"] for n in m.get("extras", {}).get("targetNames", [])]
    assert names0 and set(names0) <= {"jawOpen"}
    assert read_glb(lod0).json["asset"]["extras"]["ganhead"]["blendshapeSets"] == ["arkit"]
    doc1 = read_glb(lod1).json
    assert doc1["asset"]["extras"]["ganhead"]["blendshapeSets"] == []
    assert not any(p.get("targets") for m in doc1["meshes"] for p in m["primitives"])  # skinned, no morphs
    report = validate_paths([lod0, lod1])
    assert report.passed, [i.identifier for i in report.issues]


def test_fewer_sets_make_smaller_files(asset, tmp_path):
    every = export_usd(asset, tmp_path / "all" / "toy.usdc")
    few = export_usd(
        asset, tmp_path / "few" / "toy.usdc", shape_sets=ShapeSets({"expression": 1, "pose": 1, "arkit": 0})
    )
    assert few.stat().st_size < every.stat().st_size
    every_lods, few_lods = usd_lod_bytes(every), usd_lod_bytes(few)  # the manifest's per-LOD measure
    assert few_lods["lod0"] < every_lods["lod0"]  # no ARKit shapes
    assert few_lods["lod1"] < 0.8 * every_lods["lod1"]  # no shapes at all


def test_albedo_as_jpeg_is_referenced_by_both_formats_and_validates(asset, tmp_path):
    usd = export_usd(asset, tmp_path / "toy.usdc", albedo_jpeg_quality=90)
    glb = export_glb(asset, tmp_path / "toy.glb", albedo_jpeg_quality=90)
    textures = sorted(p.name for p in (tmp_path / "textures").iterdir())
    assert "toy_lod0_albedo.jpg" in textures and "toy_lod0_normal.png" in textures
    assert not any(n.endswith("_albedo.png") for n in textures)  # each map stored once, in one format
    assert (tmp_path / "textures" / "toy_lod0_albedo.jpg").read_bytes()[:3] == b"\xff\xd8\xff"
    stage = Usd.Stage.Open(str(usd))
    files = {
        UsdShade.Shader(p).GetInput("file").Get().path
        for p in stage.Traverse()
        if UsdShade.Shader(p) and UsdShade.Shader(p).GetIdAttr().Get() == "UsdUVTexture"
    }
    assert "./textures/toy_lod0_albedo.jpg" in files
    images = {i["uri"]: i["mimeType"] for i in read_glb(glb).json["images"]}
    assert images["textures/toy_lod0_albedo.jpg"] == "image/jpeg"
    assert images["textures/toy_lod0_normal.png"] == "image/png"
    report = validate_paths([usd, glb])
    assert report.passed, [i.identifier for i in report.issues]


def test_coarse_lods_can_shade_without_a_normal_map(asset, tmp_path):
    usd = export_usd(asset, tmp_path / "toy.usdc", normal_map_lods=1)
    glb1 = export_glb(asset, tmp_path / "toy_lod1.glb", lod="lod1", normal_map=False)
    textures = sorted(p.name for p in (tmp_path / "textures").iterdir())
    assert "toy_lod0_normal.png" in textures and "toy_lod1_normal.png" not in textures
    stage = Usd.Stage.Open(str(usd))
    stage.SetEditTarget(stage.GetSessionLayer())
    vset = stage.GetPrimAtPath("/toy").GetVariantSets().GetVariantSet("LOD")
    modes = {}
    for lod in ("lod0", "lod1"):
        vset.SetVariantSelection(lod)
        modes[lod] = stage.GetPrimAtPath("/toy/Looks/Skin").GetAttribute("ganhead:normalMap").Get()
    assert modes == {"lod0": "texture", "lod1": "flat"}
    doc = read_glb(glb1).json
    assert all("normalTexture" not in m and m["extras"]["normalMap"] == "flat" for m in doc["materials"])
    assert all("TANGENT" not in p["attributes"] for m in doc["meshes"] for p in m["primitives"])  # no normal map
    report = validate_paths([usd, glb1])
    assert report.passed, [i.identifier for i in report.issues]
