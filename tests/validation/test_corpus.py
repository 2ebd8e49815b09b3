"""Real exports: the clean toy asset passes with zero issues; a corpus of deliberately broken copies
(one defect each, made with pxr or by editing bytes) is each caught by its own rule and nothing else.

Where OpenUSD's validators see the very same defect (a retyped SkelRoot, an unresolvable texture),
their identifier is part of the expected set: both checkers agree, nothing unrelated is reported.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from pipeline.validation import Severity, validate_paths
from pipeline.validation.glb import parse_glb

MESH = "/toy/Geom/Head"


def lod(stage: Usd.Stage, name: str = "lod0") -> Usd.EditContext:
    """Select LOD ``name`` and return the edit context that writes inside that variant."""
    vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("LOD")
    vset.SetVariantSelection(name)
    return vset.GetVariantEditContext()


def _edit_array(attr: Usd.Attribute, change: Callable[[np.ndarray], None], vt_type, time=None) -> None:
    value = np.array(attr.Get() if time is None else attr.Get(time))
    change(value)
    out = vt_type.FromNumpy(np.ascontiguousarray(value))
    attr.Set(out) if time is None else attr.Set(out, time)


def nan_point(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage):
        points = stage.GetPrimAtPath(MESH).GetAttribute("points")
        _edit_array(points, lambda v: v.__setitem__((3, 1), np.nan), Vt.Vec3fArray)


def drop_skel_root(stage: Usd.Stage, folder: Path) -> None:
    stage.GetDefaultPrim().SetTypeName("Xform")


def weight_sum_08(stage: Usd.Stage, folder: Path) -> None:
    def scale(v: np.ndarray) -> None:
        v[:4] *= 0.8  # the first point's four weights

    with lod(stage):
        _edit_array(stage.GetPrimAtPath(MESH).GetAttribute("primvars:skel:jointWeights"), scale, Vt.FloatArray)


def joint_index_7(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage):
        _edit_array(
            stage.GetPrimAtPath(MESH).GetAttribute("primvars:skel:jointIndices"),
            lambda v: v.__setitem__(0, 7),
            Vt.IntArray,
        )


def element_size_5(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage):
        UsdGeom.Primvar(stage.GetPrimAtPath(MESH).GetAttribute("primvars:skel:jointWeights")).SetElementSize(5)


def missing_texture(stage: Usd.Stage, folder: Path) -> None:
    os.unlink(folder / "textures" / "toy_lod0_albedo.png")


def token_without_target(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage):
        attr = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH)).GetBlendShapesAttr()
        attr.Set(list(attr.Get()) + ["exp_49_pos"])


def offsets_size_mismatch(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage):
        attr = stage.GetPrimAtPath(f"{MESH}/exp_00_pos").GetAttribute("offsets")
        attr.Set(list(attr.Get())[:-1])


def catmull_clark(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage):
        UsdGeom.Mesh(stage.GetPrimAtPath(MESH)).GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.catmullClark)


def uv_at_1_5(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage):
        primvar = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(MESH)).GetPrimvar("st")
        _edit_array(primvar.GetAttr(), lambda v: v.__setitem__(0, (1.5, 0.5)), Vt.Vec2fArray)


def split_weight_1_3(stage: Usd.Stage, folder: Path) -> None:
    attr = stage.GetPrimAtPath("/toy/Skel/Anim").GetAttribute("blendShapeWeights")
    time = attr.GetTimeSamples()[3]
    _edit_array(attr, lambda v: v.__setitem__(0, 1.3), Vt.FloatArray, time)


def lod_over_budget(stage: Usd.Stage, folder: Path) -> None:
    root = stage.GetDefaultPrim()
    root.CreateAttribute("ganhead:lodFaceBudgets", Sdf.ValueTypeNames.IntArray).Set(Vt.IntArray([1000, 50]))


def wrong_joint_name(stage: Usd.Stage, folder: Path) -> None:
    attr = stage.GetPrimAtPath("/toy/Skel").GetAttribute("joints")
    joints = list(attr.Get())
    joints[2] = "root/neck/mandible"
    attr.Set(joints)


def unreadable_texture(stage: Usd.Stage, folder: Path) -> None:
    (folder / "textures" / "toy_lod1_normal.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not a PNG")


def nan_animation_sample(stage: Usd.Stage, folder: Path) -> None:
    attr = stage.GetPrimAtPath("/toy/Skel/Anim").GetAttribute("rotations")
    time = attr.GetTimeSamples()[-1]
    quats = list(attr.Get(time))
    quats[2] = Gf.Quatf(float("nan"), 0.0, 0.0, 0.0)
    attr.Set(Vt.QuatfArray(quats), time)


def missing_weight_mode(stage: Usd.Stage, folder: Path) -> None:
    stage.GetDefaultPrim().RemoveProperty("ganhead:blendshapeWeightMode")


def exploding_expression(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage, "lod1"):
        _edit_array(
            stage.GetPrimAtPath(f"{MESH}/exp_00_pos").GetAttribute("offsets"),
            lambda v: v.__imul__(1000.0),
            Vt.Vec3fArray,
        )


def st_not_indexed(stage: Usd.Stage, folder: Path) -> None:
    with lod(stage):
        UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(MESH)).GetPrimvar("st").BlockIndices()


def animation_misses_a_joint(stage: Usd.Stage, folder: Path) -> None:
    attr = stage.GetPrimAtPath("/toy/Skel/Anim").GetAttribute("rotations")
    time = attr.GetTimeSamples()[2]
    attr.Set(Vt.QuatfArray(list(attr.Get(time))[:4]), time)  # 4 rotations for 5 joints: only UsdSkel notices


# name → (mutation, expected {(identifier, prim path of the site)})
CORPUS: dict[str, tuple[Callable[[Usd.Stage, Path], None], set[tuple[str, str]]]] = {
    "drop_skel_root": (
        drop_skel_root,
        {
            ("ganhead:SkelRootPresent.NotSkelRoot", "/toy"),
            ("usdSkelValidators:SkelBindingApiValidator.InvalidSkelBindingAPIApply", "/toy/Skel"),
            ("usdSkelValidators:SkelBindingApiValidator.InvalidSkelBindingAPIApply", "/toy{LOD=lod0}Geom/Head"),
            ("usdSkelValidators:SkelBindingApiValidator.InvalidSkelBindingAPIApply", "/toy{LOD=lod1}Geom/Head"),
        },
    ),
    "nan_point": (nan_point, {("ganhead:FiniteValues.NonFiniteValue", "/toy{LOD=lod0}Geom/Head")}),
    "weight_sum_08": (weight_sum_08, {("ganhead:JointWeightsNormalized.WeightSumNotOne", "/toy{LOD=lod0}Geom/Head")}),
    "joint_index_7": (joint_index_7, {("ganhead:JointIndicesInRange.IndexOutOfRange", "/toy{LOD=lod0}Geom/Head")}),
    "element_size_5": (
        element_size_5,
        {("ganhead:JointInfluencesConsistent.ElementSizeMismatch", "/toy{LOD=lod0}Geom/Head")},
    ),
    "missing_texture": (
        missing_texture,
        {
            ("ganhead:TexturesResolve.MissingTexture", "/toy{LOD=lod0}Looks/Skin/albedoTex"),
            ("usdUtilsValidators:MissingReferenceValidator.UnresolvableDependency", ""),
        },
    ),
    "token_without_target": (
        token_without_target,
        {("ganhead:BlendShapeTargetsMatch.CountMismatch", "/toy{LOD=lod0}Geom/Head")},
    ),
    "offsets_size_mismatch": (
        offsets_size_mismatch,
        {("ganhead:BlendShapeOffsetsValid.SizeMismatch", "/toy{LOD=lod0}Geom/Head/exp_00_pos")},
    ),
    "catmull_clark": (catmull_clark, {("ganhead:SubdivisionNone.NotNone", "/toy{LOD=lod0}Geom/Head")}),
    "uv_at_1_5": (uv_at_1_5, {("ganhead:UVsInRange.OutOfRange", "/toy{LOD=lod0}Geom/Head")}),
    "split_weight_1_3": (split_weight_1_3, {("ganhead:SplitWeightsInRange.WeightOutOfRange", "/toy/Skel/Anim")}),
    "lod_over_budget": (lod_over_budget, {("ganhead:TriangleBudget.OverBudget", "/toy{LOD=lod1}")}),
    "wrong_joint_name": (wrong_joint_name, {("ganhead:SkeletonJoints.WrongJointNames", "/toy/Skel")}),
    "unreadable_texture": (
        unreadable_texture,
        {("ganhead:TexturesResolve.UnreadableTexture", "/toy{LOD=lod1}Looks/Skin/normalTex")},
    ),
    "nan_animation_sample": (nan_animation_sample, {("ganhead:FiniteValues.NonFiniteValue", "/toy/Skel/Anim")}),
    "missing_weight_mode": (missing_weight_mode, {("ganhead:SplitWeightsInRange.MissingWeightMode", "/toy")}),
    "exploding_expression": (
        exploding_expression,
        {("ganhead:ProbePoses.UnboundedSkinnedPoints", "/toy{LOD=lod1}Geom/Head")},
    ),
    "animation_misses_a_joint": (
        animation_misses_a_joint,
        {
            ("ganhead:NoTfDiagnostics.TfWarning", "/toy{LOD=lod0}Geom/Head"),
            ("ganhead:NoTfDiagnostics.TfWarning", "/toy{LOD=lod1}Geom/Head"),
        },
    ),
    "st_not_indexed": (st_not_indexed, {("ganhead:StPrimvarLayout.NotIndexed", "/toy{LOD=lod0}Geom/Head")}),
}


def _found(path: Path) -> set[tuple[str, str]]:
    report = validate_paths([path])
    assert not report.passed
    return {(i.identifier, i.site[1]) for i in report.issues}


@pytest.mark.parametrize("kind", ["usdc", "usda", "usdz", "glb", "glb_anim"])
def test_clean_export_has_zero_issues(clean_exports: dict[str, Path], kind: str) -> None:
    report = validate_paths([clean_exports[kind]])
    assert [i.one_line() for i in report.issues] == []
    assert report.passed
    (asset,) = report.assets
    assert all(r.status == "passed" for r in asset.results)


def test_usdz_runs_the_usdz_validators(clean_exports: dict[str, Path]) -> None:
    plain = {r.rule for r in validate_paths([clean_exports["usdc"]]).assets[0].results}
    package = {r.rule for r in validate_paths([clean_exports["usdz"]]).assets[0].results}
    assert "usdUtilsValidators:UsdzPackageValidator" in package - plain
    assert "usdUtilsValidators:RootPackageValidator" not in package


@pytest.mark.parametrize("name", sorted(CORPUS))
def test_broken_copy_is_caught_by_its_rule_only(copy_export, name: str) -> None:
    mutate, expected = CORPUS[name]
    path = copy_export("usdc")
    stage = Usd.Stage.Open(str(path))
    mutate(stage, path.parent)
    lod(stage, "lod0")  # leave the authored selection as exported
    stage.Save()
    del stage
    found = _found(path)
    assert found == expected


def test_every_issue_of_the_corpus_is_an_error(copy_export) -> None:
    path = copy_export("usdc")
    stage = Usd.Stage.Open(str(path))
    for mutate in (catmull_clark, uv_at_1_5, joint_index_7):
        mutate(stage, path.parent)
    stage.Save()
    del stage
    issues = validate_paths([path]).issues
    assert {i.identifier for i in issues} == {
        "ganhead:SubdivisionNone.NotNone",
        "ganhead:UVsInRange.OutOfRange",
        "ganhead:JointIndicesInRange.IndexOutOfRange",
    }
    assert all(i.severity is Severity.ERROR for i in issues)
    assert all(i.site[0] == str(path) for i in issues)


def test_corrupt_usd_file_does_not_open(copy_export) -> None:
    path = copy_export("usda")
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    report = validate_paths([path])
    assert {(i.identifier, i.site) for i in report.issues} == {("ganhead:StageOpens.CannotOpen", (str(path), ""))}
    skipped = [r for r in report.assets[0].results if r.status == "skipped"]
    assert skipped and all(r.skipped == "the stage did not open" for r in skipped)


@pytest.mark.parametrize(
    ("name", "damage", "error"),
    [
        ("truncated", lambda data: data[: len(data) - 100], "ganhead:GlbStructure.LengthMismatch"),
        ("bad magic", lambda data: b"gltf" + data[4:], "ganhead:GlbStructure.BadHeader"),
        ("bad json", lambda data: data[:20] + b"{" * 8 + data[28:], "ganhead:GlbStructure.BadJson"),
    ],
)
def test_broken_glb_is_caught(copy_export, name: str, damage, error: str) -> None:
    path = copy_export("glb")
    path.write_bytes(damage(path.read_bytes()))
    report = validate_paths([path])
    assert [i.identifier for i in report.issues] == [error], name
    assert not report.passed


def test_split_glb_with_a_weight_of_1_3_is_caught(copy_export) -> None:
    path = copy_export("glb_anim")
    data = bytearray(path.read_bytes())
    glb = parse_glb(bytes(data))
    (ci, channel), *_ = [
        (i, c) for i, c in enumerate(glb.json["animations"][0]["channels"]) if c["target"]["path"] == "weights"
    ]
    output = glb.json["animations"][0]["samplers"][channel["sampler"]]["output"]
    assert glb.json["accessors"][output]["componentType"] == 5126  # float weights
    start, _, _ = glb.accessor_span(output)
    bin_offset = len(data) - len(glb.bin)  # the BIN chunk is the file's tail
    data[bin_offset + start : bin_offset + start + 4] = np.float32(1.3).tobytes()
    path.write_bytes(bytes(data))
    report = validate_paths([path])
    assert [(i.identifier, i.site[1]) for i in report.issues] == [
        ("ganhead:GlbSplitWeightsInRange.WeightOutOfRange", f"/animations/0/channels/{ci}")
    ]
