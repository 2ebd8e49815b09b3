"""ganhead:AvatarParts on a real multi-part asset: clean when exported, one issue per defect."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

import exporters.usd  # noqa: F401  (registers the schema before any stage exists)
from exporters.usd import export_usd
from pipeline.head_asset import head_asset
from pipeline.model.head_model import load_head_model
from pipeline.validation import validate_paths

RULE = "ganhead:AvatarParts"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("parts")
    asset = head_asset(load_head_model(), folder / "tex", betas_seed=2, lod_face_budgets=[2000], texture_size=64)
    return export_usd(asset, folder / "head.usda")


def _issues(path) -> set[tuple[str, str]]:
    report = validate_paths([path], suite=("parts",))
    return {
        (i.identifier, i.site[1])
        for a in report.assets
        for r in a.results
        for i in r.issues
        if i.identifier.startswith(RULE)
    }


def _broken(exported, tmp_path, edit) -> object:
    stage = Usd.Stage.Open(str(exported))
    vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("LOD")
    for name in vset.GetVariantNames():
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            edit(stage)
    vset.SetVariantSelection("lod0")
    out = tmp_path / "broken" / exported.name
    out.parent.mkdir()
    (out.parent / "textures").symlink_to(exported.parent / "textures")
    stage.GetRootLayer().Export(str(out))
    return out


def test_the_exported_parts_pass(exported):
    assert _issues(exported) == set()


def test_an_eyeball_skinned_to_the_neck_is_not_rigid(exported, tmp_path):
    def edit(stage):
        prim = stage.GetPrimAtPath("/head/Geom/LeftEye")
        api = UsdSkel.BindingAPI(prim)
        idx = np.array(api.GetJointIndicesPrimvar().Get(), np.int32)
        idx[::4] = 1  # the dominant influence now names the neck
        api.GetJointIndicesPrimvar().Set(Vt.IntArray.FromNumpy(idx))

    found = _issues(_broken(exported, tmp_path, edit))
    assert {i for i, _ in found} == {f"{RULE}.EyeNotRigid"}
    assert all(p.endswith("Geom/LeftEye") for _, p in found)


def test_unknown_renamed_and_empty_parts_are_named(exported, tmp_path):
    def edit(stage):
        stage.GetPrimAtPath("/head/Geom/RightEye").GetAttribute("ganhead:part").Set("tail")
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/head/Geom/LeftEye"))
        mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray())
        mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray())

    found = {i for i, _ in _issues(_broken(exported, tmp_path, edit))}
    assert found == {f"{RULE}.UnknownPart", f"{RULE}.EmptyPart"}


def test_a_missing_skin_mesh_is_reported(exported, tmp_path):
    def edit(stage):
        stage.GetPrimAtPath("/head/Geom/Head").GetAttribute("ganhead:part").Set(Sdf.ValueBlock())

    found = {i for i, _ in _issues(_broken(exported, tmp_path, edit))}
    assert f"{RULE}.MissingSkin" in found
