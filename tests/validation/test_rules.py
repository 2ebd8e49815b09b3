"""Per rule: the smallest bad asset gives exactly the expected issue (identifier, severity, site),
and once fixed, none. Stages are built in memory (`_stages.avatar_stage`), GLBs by hand (`_glb`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdSkel, Vt

from pipeline.validation import Severity
from pipeline.validation import rules_files as rf
from pipeline.validation import rules_gltf as rg
from pipeline.validation import rules_skel as rs
from pipeline.validation import rules_usd as ru
from pipeline.validation.context import Diagnostic, GlbAsset, UsdAsset
from pipeline.validation.glb import GlbError, parse_glb

from ._glb import glb_arrays, glb_bytes, glb_json, pack
from ._stages import ANIM, DISPLAY, MESH, ROOT, SKEL, asset_of, avatar_stage, run_rule, textured_stage

E, W = Severity.ERROR, Severity.WARNING


def found(rule, stage, **kwargs) -> list[tuple[str, Severity, str]]:
    """(identifier, severity, prim path) of every issue, after checking the site names our file."""
    issues = run_rule(rule, stage, **kwargs)
    assert all(i.site[0] == DISPLAY for i in issues)
    return triples(issues)


def triples(issues) -> list[tuple[str, Severity, str]]:
    return [(i.identifier, i.severity, i.site[1]) for i in issues]


def attr(stage: Usd.Stage, path: str) -> Usd.Attribute:
    prim_path, name = path.split(".", 1)
    return stage.GetPrimAtPath(prim_path).GetAttribute(name)


@pytest.fixture
def stage() -> Usd.Stage:
    return avatar_stage()


def test_the_minimal_avatar_passes_every_usd_rule(stage: Usd.Stage) -> None:
    from pipeline.validation.registry import AppliesTo, RuleRegistry

    for rule in RuleRegistry(entry_points=False).rules():
        if rule.applies_to is not AppliesTo.GLB_FILE:
            assert run_rule(rule, stage) == [], rule.name


# --- file and stage rules -------------------------------------------------------------------


def test_stage_opens() -> None:
    bad = UsdAsset(path=Path(DISPLAY), display=DISPLAY, open_error="Failed to open layer @mem.usda@")
    issues = ru.check_stage_opens(bad)
    assert [(i.identifier, i.severity, i.site) for i in issues] == [("ganhead:StageOpens.CannotOpen", E, (DISPLAY, ""))]
    assert "Failed to open layer" in issues[0].message
    bad.open_error = None
    assert ru.check_stage_opens(bad) == []


def test_no_tf_diagnostics_reports_composition_warnings(stage: Usd.Stage) -> None:
    asset = asset_of(stage)
    asset.diagnostics = [Diagnostic("warning", "Could not open asset @missing.usda@", "Sdf_Open")]
    issues = ru.check_no_tf_diagnostics(asset)
    assert [(i.identifier, i.severity, i.site) for i in issues] == [
        ("ganhead:NoTfDiagnostics.TfWarning", E, (DISPLAY, ""))
    ]
    assert "missing.usda" in issues[0].message
    asset.diagnostics = [Diagnostic("status", "informational", "x")]
    assert ru.check_no_tf_diagnostics(asset) == []


def test_no_tf_diagnostics_reports_warnings_while_skinning(stage: Usd.Stage) -> None:
    # one animation sample with 4 joint rotations for 5 joints: only UsdSkel notices, with a warning
    rotations = attr(stage, f"{ANIM}.rotations")
    good = rotations.Get(2.0)
    rotations.Set(Vt.QuatfArray(list(good)[:4]), 2.0)
    issues = run_rule(ru.check_no_tf_diagnostics, stage)
    assert issues and set(triples(issues)) == {("ganhead:NoTfDiagnostics.TfWarning", E, MESH)}
    assert any("Size of rotations [4]" in i.message for i in issues)
    rotations.Set(good, 2.0)
    assert found(ru.check_no_tf_diagnostics, stage) == []


def test_stage_metadata(stage: Usd.Stage) -> None:
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)  # Omniverse / Isaac Sim assets (export.usd.up_axis: Z)
    assert found(ru.check_stage_metadata, stage) == []
    stage.SetMetadata("upAxis", "X")  # not an axis USD allows
    assert found(ru.check_stage_metadata, stage) == [("ganhead:StageMetadata.UpAxisNotYOrZ", E, "")]
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    assert found(ru.check_stage_metadata, stage) == [("ganhead:StageMetadata.MetersPerUnitNotOne", E, "")]
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(30)
    assert found(ru.check_stage_metadata, stage) == [("ganhead:StageMetadata.TimeCodesPerSecondMismatch", E, "")]
    stage.SetTimeCodesPerSecond(24)
    assert found(ru.check_stage_metadata, stage) == []


def test_skel_root_present(stage: Usd.Stage) -> None:
    root = stage.GetPrimAtPath(ROOT)
    root.SetTypeName("Xform")
    assert found(ru.check_skel_root_present, stage) == [("ganhead:SkelRootPresent.NotSkelRoot", E, ROOT)]
    root.SetTypeName("SkelRoot")
    Usd.ModelAPI(root).SetKind(Kind.Tokens.group)
    assert found(ru.check_skel_root_present, stage) == [("ganhead:SkelRootPresent.WrongKind", E, ROOT)]
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    stage.ClearDefaultPrim()
    assert found(ru.check_skel_root_present, stage) == [("ganhead:SkelRootPresent.MissingDefaultPrim", E, "")]
    stage.SetDefaultPrim(root)
    assert found(ru.check_skel_root_present, stage) == []


def test_avatar_metadata(stage: Usd.Stage) -> None:
    root = stage.GetPrimAtPath(ROOT)
    root.AddAppliedSchema("GanheadAvatarAPI")  # what files before metadata version 2 carried
    assert found(ru.check_avatar_metadata, stage) == [("ganhead:AvatarMetadata.UnregisteredAvatarAPI", E, ROOT)]
    root.RemoveAppliedSchema("GanheadAvatarAPI")
    model_hash = root.GetAttribute("ganhead:modelHash").Get()
    root.RemoveProperty("ganhead:modelHash")
    issues = run_rule(ru.check_avatar_metadata, stage)
    assert [(i.identifier, i.site[1]) for i in issues] == [("ganhead:AvatarMetadata.MissingMetadata", ROOT)]
    assert "ganhead:modelHash" in issues[0].message
    root.CreateAttribute("ganhead:modelHash", Sdf.ValueTypeNames.String).Set(model_hash)
    root.ClearAssetInfoByKey("version")
    assert found(ru.check_avatar_metadata, stage) == [("ganhead:AvatarMetadata.MissingAssetInfo", E, ROOT)]
    root.SetAssetInfoByKey("version", "1")
    assert found(ru.check_avatar_metadata, stage) == []


def test_lod_variants(stage: Usd.Stage) -> None:
    root = stage.GetPrimAtPath(ROOT)
    vset = root.GetVariantSets().GetVariantSet("LOD")
    vset.AddVariant("high")
    assert found(ru.check_lod_variants, stage) == [("ganhead:LodVariants.BadVariantNames", E, ROOT)]
    vset.AddVariant("lod1")
    vset.SetVariantSelection("lod1")
    assert set(found(ru.check_lod_variants, stage)) == {
        ("ganhead:LodVariants.BadVariantNames", E, ROOT),
        ("ganhead:LodVariants.DefaultSelectionNotLod0", E, ROOT),
    }
    bare = avatar_stage(lod_variants=False)
    assert found(ru.check_lod_variants, bare) == [("ganhead:LodVariants.MissingLodVariantSet", E, ROOT)]
    assert found(ru.check_lod_variants, avatar_stage()) == []


def test_finite_values(stage: Usd.Stage) -> None:
    points = attr(stage, f"{MESH}.points")
    good = points.Get()
    bad = np.array(good)
    bad[2, 0] = np.nan
    points.Set(Vt.Vec3fArray.FromNumpy(bad))
    assert found(ru.check_finite_values, stage) == [("ganhead:FiniteValues.NonFiniteValue", E, MESH)]
    points.Set(good)
    rotations = attr(stage, f"{ANIM}.rotations")
    quats = list(rotations.Get(2.0))
    quats[1] = Gf.Quatf(float("inf"), 0, 0, 0)
    rotations.Set(Vt.QuatfArray(quats), 2.0)
    issues = run_rule(ru.check_finite_values, stage)
    assert [(i.identifier, i.site[1]) for i in issues] == [("ganhead:FiniteValues.NonFiniteValue", ANIM)]
    assert "rotations" in issues[0].message and "time 2" in issues[0].message
    rotations.Set(Vt.QuatfArray([Gf.Quatf(1, 0, 0, 0)] * 5), 2.0)
    bind = attr(stage, f"{SKEL}.bindTransforms")
    matrices = list(bind.Get())
    matrices[4] = Gf.Matrix4d(float("nan"))
    bind.Set(Vt.Matrix4dArray(matrices))
    assert found(ru.check_finite_values, stage) == [("ganhead:FiniteValues.NonFiniteValue", E, SKEL)]
    assert found(ru.check_finite_values, avatar_stage()) == []


def test_mesh_topology(stage: Usd.Stage) -> None:
    indices = attr(stage, f"{MESH}.faceVertexIndices")
    good = list(indices.Get())
    indices.Set([9] + good[1:])
    assert found(ru.check_mesh_topology, stage) == [("ganhead:MeshTopology.FaceIndexOutOfRange", E, MESH)]
    indices.Set(good)
    counts = attr(stage, f"{MESH}.faceVertexCounts")
    counts.Set([3, 3, 3, 4])
    assert found(ru.check_mesh_topology, stage) == [("ganhead:MeshTopology.CountsMismatch", E, MESH)]
    counts.Set([3, 3, 3, 3])
    normals = attr(stage, f"{MESH}.normals")
    good_normals = normals.Get()
    normals.Set(list(good_normals)[:3])
    assert found(ru.check_mesh_topology, stage) == [("ganhead:MeshTopology.NormalsCountMismatch", E, MESH)]
    normals.Set(good_normals)
    attr(stage, f"{MESH}.orientation").Set(UsdGeom.Tokens.leftHanded)
    assert found(ru.check_mesh_topology, stage) == [("ganhead:MeshTopology.LeftHanded", E, MESH)]
    attr(stage, f"{MESH}.orientation").Set(UsdGeom.Tokens.rightHanded)
    assert found(ru.check_mesh_topology, stage) == []


def test_subdivision_none(stage: Usd.Stage) -> None:
    scheme = attr(stage, f"{MESH}.subdivisionScheme")
    scheme.Set(UsdGeom.Tokens.catmullClark)
    assert found(ru.check_subdivision_none, stage) == [("ganhead:SubdivisionNone.NotNone", E, MESH)]
    scheme.Clear()  # the schema default is catmullClark, which DCCs subdivide
    issues = run_rule(ru.check_subdivision_none, stage)
    assert [i.identifier for i in issues] == ["ganhead:SubdivisionNone.NotNone"]
    assert "unauthored" in issues[0].message
    scheme.Set(UsdGeom.Tokens.none)
    assert found(ru.check_subdivision_none, stage) == []


def test_st_primvar_layout(stage: Usd.Stage) -> None:
    st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(MESH)).GetPrimvar("st")
    st.SetInterpolation(UsdGeom.Tokens.vertex)
    assert found(ru.check_st_primvar, stage) == [("ganhead:StPrimvarLayout.NotFaceVarying", E, MESH)]
    st.SetInterpolation(UsdGeom.Tokens.faceVarying)
    good = st.GetIndices()
    st.SetIndices(Vt.IntArray([7] + list(good)[1:]))
    assert found(ru.check_st_primvar, stage) == [("ganhead:StPrimvarLayout.IndexOutOfRange", E, MESH)]
    st.SetIndices(Vt.IntArray(list(good)[:-1]))
    assert found(ru.check_st_primvar, stage) == [("ganhead:StPrimvarLayout.IndexCountMismatch", E, MESH)]
    st.BlockIndices()
    assert found(ru.check_st_primvar, stage) == [("ganhead:StPrimvarLayout.NotIndexed", E, MESH)]
    st.SetIndices(good)
    assert found(ru.check_st_primvar, stage) == []
    UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(MESH)).RemovePrimvar("st")
    assert found(ru.check_st_primvar, stage) == [("ganhead:StPrimvarLayout.MissingSt", E, MESH)]


def test_uvs_in_range(stage: Usd.Stage) -> None:
    st = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(MESH)).GetPrimvar("st")
    good = st.Get()
    values = np.array(good)
    values[3] = (1.5, 0.5)
    st.Set(Vt.Vec2fArray.FromNumpy(values))
    issues = run_rule(ru.check_uvs_in_range, stage)
    assert triples(issues) == [("ganhead:UVsInRange.OutOfRange", E, MESH)]
    assert "1.5" in issues[0].message
    st.Set(good)
    assert found(ru.check_uvs_in_range, stage) == []


def test_triangle_budget(stage: Usd.Stage) -> None:
    budgets = attr(stage, f"{ROOT}.ganhead:lodFaceBudgets")
    budgets.Set(Vt.IntArray([3]))  # the tetrahedron has 4 triangles
    issues = run_rule(ru.check_triangle_budget, stage)
    assert triples(issues) == [("ganhead:TriangleBudget.OverBudget", E, ROOT)]
    assert "4 triangles, budget 3 (ganhead:lodFaceBudgets)" in issues[0].message
    # --budget overrides the asset's own budget, both ways
    assert found(ru.check_triangle_budget, stage, budgets={"lod0": 4}) == []
    budgets.Set(Vt.IntArray([100]))
    issues = run_rule(ru.check_triangle_budget, stage, budgets={"lod0": 2})
    assert [i.identifier for i in issues] == ["ganhead:TriangleBudget.OverBudget"]
    assert "(--budget)" in issues[0].message
    assert found(ru.check_triangle_budget, stage) == []
    assert found(ru.check_triangle_budget, stage, budgets={"lod1": 1}) == []  # another LOD's budget


def test_triangle_budget_site_names_the_variant(stage: Usd.Stage) -> None:
    issues = run_rule(ru.check_triangle_budget, stage, budgets={"lod0": 1}, variant="lod0")
    assert [i.site[1] for i in issues] == ["/toy{LOD=lod0}"]


# --- skeleton and skinning ---------------------------------------------------------------------


def test_skeleton_joints(stage: Usd.Stage) -> None:
    joints = attr(stage, f"{SKEL}.joints")
    good = list(joints.Get())
    joints.Set(good[:2] + ["root/neck/mandible"] + good[3:])
    assert found(rs.check_skeleton_joints, stage) == [("ganhead:SkeletonJoints.WrongJointNames", E, SKEL)]
    joints.Set(good[:4])
    assert set(found(rs.check_skeleton_joints, stage)) == {
        ("ganhead:SkeletonJoints.WrongJointCount", E, SKEL),
        ("ganhead:SkeletonJoints.TransformCountMismatch", E, SKEL),
    }
    joints.Set(good)
    rest = attr(stage, f"{SKEL}.restTransforms")
    rest_value = rest.Get()
    rest.Clear()
    assert found(rs.check_skeleton_joints, stage) == [("ganhead:SkeletonJoints.MissingTransforms", E, SKEL)]
    rest.Set(rest_value)
    assert found(rs.check_skeleton_joints, stage) == []


def test_joint_influences_consistent(stage: Usd.Stage) -> None:
    api = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH))
    weights = api.GetJointWeightsPrimvar()
    weights.SetElementSize(5)
    assert found(rs.check_joint_influences, stage) == [
        ("ganhead:JointInfluencesConsistent.ElementSizeMismatch", E, MESH)
    ]
    weights.SetElementSize(4)
    good = weights.Get()
    weights.Set(Vt.FloatArray(list(good)[:-4]))
    assert found(rs.check_joint_influences, stage) == [("ganhead:JointInfluencesConsistent.SizeMismatch", E, MESH)]
    weights.Set(good)
    weights.SetInterpolation(UsdGeom.Tokens.constant)
    assert found(rs.check_joint_influences, stage) == [("ganhead:JointInfluencesConsistent.BadInterpolation", E, MESH)]
    weights.SetInterpolation(UsdGeom.Tokens.vertex)
    api.GetSkeletonRel().ClearTargets(True)
    assert found(rs.check_joint_influences, stage) == [("ganhead:JointInfluencesConsistent.MissingSkeleton", E, MESH)]
    api.GetSkeletonRel().SetTargets([Sdf.Path(SKEL)])
    assert found(rs.check_joint_influences, stage) == []


def test_joint_indices_in_range(stage: Usd.Stage) -> None:
    indices = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH)).GetJointIndicesPrimvar()
    good = indices.Get()
    bad = list(good)
    bad[5] = 7  # point 1, second influence
    indices.Set(Vt.IntArray(bad))
    issues = run_rule(rs.check_joint_indices_in_range, stage)
    assert triples(issues) == [("ganhead:JointIndicesInRange.IndexOutOfRange", E, MESH)]
    assert "point 1" in issues[0].message and "0..4" in issues[0].message
    bad[5] = -1
    indices.Set(Vt.IntArray(bad))
    assert [i.identifier for i in run_rule(rs.check_joint_indices_in_range, stage)] == [
        "ganhead:JointIndicesInRange.IndexOutOfRange"
    ]
    indices.Set(good)
    assert found(rs.check_joint_indices_in_range, stage) == []


def test_joint_weights_normalized(stage: Usd.Stage) -> None:
    weights = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH)).GetJointWeightsPrimvar()
    good = np.array(weights.Get())
    bad = good.copy()
    bad[:4] *= 0.8
    weights.Set(Vt.FloatArray.FromNumpy(bad))
    issues = run_rule(rs.check_joint_weights_normalized, stage)
    assert triples(issues) == [("ganhead:JointWeightsNormalized.WeightSumNotOne", E, MESH)]
    assert "0.8" in issues[0].message
    bad = good.copy()
    bad[:4] = [0.7, 0.3, 0.1, -0.1]
    weights.Set(Vt.FloatArray.FromNumpy(bad))
    assert found(rs.check_joint_weights_normalized, stage) == [
        ("ganhead:JointWeightsNormalized.NegativeWeight", E, MESH)
    ]
    bad[:4] = [0.1, 0.6, 0.3, 0.0]
    weights.Set(Vt.FloatArray.FromNumpy(bad))
    assert found(rs.check_joint_weights_normalized, stage) == [("ganhead:JointWeightsNormalized.NotSorted", W, MESH)]
    weights.Set(Vt.FloatArray.FromNumpy(good))
    assert found(rs.check_joint_weights_normalized, stage) == []


def test_blendshape_targets_match(stage: Usd.Stage) -> None:
    api = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH))
    tokens = api.GetBlendShapesAttr()
    good = list(tokens.Get())
    tokens.Set(good + ["exp_01_pos"])
    issues = run_rule(rs.check_blendshape_targets, stage)
    assert triples(issues) == [("ganhead:BlendShapeTargetsMatch.CountMismatch", E, MESH)]
    assert "exp_01_pos" in issues[0].message
    tokens.Set([good[1], good[0], good[2]])
    assert found(rs.check_blendshape_targets, stage) == [("ganhead:BlendShapeTargetsMatch.NameMismatch", E, MESH)]
    tokens.Set(good)
    targets = api.GetBlendShapeTargetsRel()
    paths = targets.GetTargets()
    targets.SetTargets(paths[:2] + [Sdf.Path(SKEL)])
    assert found(rs.check_blendshape_targets, stage) == [("ganhead:BlendShapeTargetsMatch.BadTarget", E, SKEL)]
    targets.SetTargets(paths)
    scales = attr(stage, f"{MESH}.ganhead:blendshapeScales")
    scales.Set(Vt.FloatArray([3.0, 3.0, 1.0]))  # the _neg half must carry a negative scale
    assert found(rs.check_blendshape_targets, stage) == [("ganhead:BlendShapeTargetsMatch.BadScale", E, MESH)]
    scales.Set(Vt.FloatArray([3.0, -3.0]))
    assert found(rs.check_blendshape_targets, stage) == [
        ("ganhead:BlendShapeTargetsMatch.ScalesCountMismatch", E, MESH)
    ]
    scales.Clear()
    assert found(rs.check_blendshape_targets, stage) == [("ganhead:BlendShapeTargetsMatch.MissingScales", E, MESH)]
    scales.Set(Vt.FloatArray([3.0, -3.0, 1.0]))
    assert found(rs.check_blendshape_targets, stage) == []


def test_blendshape_offsets_valid(stage: Usd.Stage) -> None:
    shape = f"{MESH}/exp_00_neg"
    offsets, indices = attr(stage, f"{shape}.offsets"), attr(stage, f"{shape}.pointIndices")
    good = offsets.Get()
    offsets.Set(list(good) + [Gf.Vec3f(0, 0, 0)])
    issues = run_rule(rs.check_blendshape_offsets, stage)
    assert triples(issues) == [("ganhead:BlendShapeOffsetsValid.SizeMismatch", E, shape)]
    assert "3 offsets but 2 pointIndices" in issues[0].message
    offsets.Set(good)
    indices.Set(Vt.IntArray([0, 9]))
    assert found(rs.check_blendshape_offsets, stage) == [("ganhead:BlendShapeOffsetsValid.IndexOutOfRange", E, shape)]
    indices.Clear()  # dense offsets need one per point
    assert found(rs.check_blendshape_offsets, stage) == [("ganhead:BlendShapeOffsetsValid.SizeMismatch", E, shape)]
    indices.Set(Vt.IntArray([0, 1]))
    assert found(rs.check_blendshape_offsets, stage) == []


def test_blendshape_names(stage: Usd.Stage) -> None:
    tokens = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESH)).GetBlendShapesAttr()
    good = list(tokens.Get())
    tokens.Set(["exp_00", "exp_00_neg", "jawOpen"])  # split mode: FLAME shapes come in halves
    assert found(rs.check_blendshape_names, stage) == [("ganhead:BlendShapeNames.UnsplitShape", E, MESH)]
    tokens.Set(["exp_00_pos", "exp_00_neg", "smirk"])
    assert found(rs.check_blendshape_names, stage) == [("ganhead:BlendShapeNames.UnknownName", W, MESH)]
    tokens.Set(good)
    assert found(rs.check_blendshape_names, stage) == []
    attr(stage, f"{ROOT}.ganhead:blendshapeWeightMode").Set("signed")
    assert found(rs.check_blendshape_names, stage) == [("ganhead:BlendShapeNames.SplitShapeInSignedMode", E, MESH)]


def test_split_weights_in_range(stage: Usd.Stage) -> None:
    weights = attr(stage, f"{ANIM}.blendShapeWeights")
    weights.Set(Vt.FloatArray([1.3, 0.0, 0.3]), 2.0)
    issues = run_rule(rs.check_split_weights_in_range, stage)
    assert triples(issues) == [("ganhead:SplitWeightsInRange.WeightOutOfRange", E, ANIM)]
    assert "1.3" in issues[0].message and "time 2" in issues[0].message
    mode = attr(stage, f"{ROOT}.ganhead:blendshapeWeightMode")
    mode.Set("signed")  # signed weights may leave [0, 1]
    assert found(rs.check_split_weights_in_range, stage) == []
    mode.Set("clamped")
    assert found(rs.check_split_weights_in_range, stage) == [("ganhead:SplitWeightsInRange.BadWeightMode", E, ROOT)]
    stage.GetPrimAtPath(ROOT).RemoveProperty("ganhead:blendshapeWeightMode")
    assert found(rs.check_split_weights_in_range, stage) == [("ganhead:SplitWeightsInRange.MissingWeightMode", E, ROOT)]
    stage.GetPrimAtPath(ROOT).CreateAttribute("ganhead:blendshapeWeightMode", Sdf.ValueTypeNames.Token).Set("split")
    weights.Set(Vt.FloatArray([0.5, 0.0, 0.3]), 2.0)
    assert found(rs.check_split_weights_in_range, stage) == []


def test_probe_poses_bound_the_deformation(stage: Usd.Stage) -> None:
    offsets = attr(stage, f"{MESH}/exp_00_pos.offsets")
    good = offsets.Get()
    offsets.Set(Vt.Vec3fArray([Gf.Vec3f(0, 0.5, 0)] * 2))  # 0.5 m per unit weight: psi = +2 blows up
    issues = run_rule(rs.check_probe_poses, stage)
    assert set(triples(issues)) == {("ganhead:ProbePoses.UnboundedSkinnedPoints", E, MESH)}
    assert all("psi +2" in i.message for i in issues)
    offsets.Set(good)
    assert found(rs.check_probe_poses, stage) == []


def test_probe_poses_find_a_broken_bind_pose(stage: Usd.Stage) -> None:
    bind = attr(stage, f"{SKEL}.bindTransforms")
    good = list(bind.Get())
    bind.Set(Vt.Matrix4dArray(good[:1] + [Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(0, 2.0, 0))] + good[2:]))
    issues = run_rule(rs.check_probe_poses, stage)
    assert {(i.identifier, i.site[1]) for i in issues} == {("ganhead:ProbePoses.UnboundedSkinnedPoints", MESH)}
    assert any("'rest'" in i.message for i in issues)
    rest = attr(stage, f"{SKEL}.restTransforms")
    rest_good = list(rest.Get())
    bind.Set(Vt.Matrix4dArray(good))
    rest.Set(Vt.Matrix4dArray([Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(1e39, 0, 0))] + rest_good[1:]))
    issues = run_rule(rs.check_probe_poses, stage)
    assert {i.identifier for i in issues} == {"ganhead:ProbePoses.NonFiniteSkinnedPoints"}
    rest.Set(Vt.Matrix4dArray(rest_good))
    assert found(rs.check_probe_poses, stage) == []


def test_probe_poses_find_meshes_usdskel_cannot_reach(stage: Usd.Stage) -> None:
    geom = stage.GetPrimAtPath("/toy/Geom")
    geom.SetTypeName("")  # a typeless ancestor is not Imageable: UsdSkel prunes it
    assert found(rs.check_probe_poses, stage) == [("ganhead:ProbePoses.NotSkinnable", E, MESH)]
    geom.SetTypeName("Scope")
    assert found(rs.check_probe_poses, stage) == []


# --- files ----------------------------------------------------------------------------------


def test_textures_resolve(tmp_path: Path) -> None:
    texture = tmp_path / "albedo.png"
    layer_dir_stage = textured_stage(texture)
    shader = "/toy/Looks/Skin/albedo"
    assert found(rf.check_textures_resolve, layer_dir_stage) == [("ganhead:TexturesResolve.MissingTexture", E, shader)]
    texture.write_bytes(b"not an image at all")
    issues = run_rule(rf.check_textures_resolve, layer_dir_stage)
    assert [(i.identifier, i.site[1]) for i in issues] == [("ganhead:TexturesResolve.UnreadableTexture", shader)]
    Image.new("RGB", (4, 4), (10, 20, 30)).save(texture)
    assert found(rf.check_textures_resolve, textured_stage(texture)) == []


def test_textures_resolve_reports_a_truncated_png(tmp_path: Path) -> None:
    texture = tmp_path / "albedo.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)).save(texture)
    texture.write_bytes(texture.read_bytes()[:200])
    assert [i.identifier for i in run_rule(rf.check_textures_resolve, textured_stage(texture))] == [
        "ganhead:TexturesResolve.UnreadableTexture"
    ]


# --- GLB ------------------------------------------------------------------------------------


def glb_found(rule, data: bytes) -> list[tuple[str, Severity, str]]:
    asset = GlbAsset(path=Path("x.glb"), display="x.glb")
    try:
        asset.glb = parse_glb(data)
    except GlbError as err:
        asset.parse_error = (err.error, err.message)
    return [(i.identifier, i.severity, i.site[1]) for i in rule(asset)]


def test_the_hand_made_glb_passes_every_glb_rule() -> None:
    for rule in (
        rg.check_glb_structure,
        rg.check_glb_accessors,
        rg.check_glb_skin,
        rg.check_glb_morph_targets,
        rg.check_glb_split_weights,
    ):
        assert glb_found(rule, glb_bytes()) == [], rule.name


@pytest.mark.parametrize(
    ("damage", "error"),
    [
        (lambda d: d[:10], "BadHeader"),
        (lambda d: b"glTX" + d[4:], "BadHeader"),
        (lambda d: d[:8] + (len(d) + 4).to_bytes(4, "little") + d[12:], "LengthMismatch"),
        (lambda d: d[:12] + (4).to_bytes(4, "little") + d[16:], "BadChunk"),
        (lambda d: d[:20] + b"[" + d[21:], "BadJson"),
    ],
)
def test_glb_structure(damage, error: str) -> None:
    assert glb_found(rg.check_glb_structure, damage(glb_bytes())) == [(f"ganhead:GlbStructure.{error}", E, "")]


def test_glb_accessors() -> None:
    arrays = glb_arrays()
    doc = glb_json(arrays)
    arrays["POSITION"][1, 0] = np.nan
    assert glb_found(rg.check_glb_accessors, pack(doc, arrays)) == [
        ("ganhead:GlbAccessors.NonFinite", E, "/accessors/0")
    ]
    arrays = glb_arrays()
    arrays["indices"] = np.array([0, 1, 3], np.uint16)
    assert glb_found(rg.check_glb_accessors, pack(doc, arrays)) == [
        ("ganhead:GlbAccessors.IndexOutOfRange", E, "/meshes/0/primitives/0")
    ]
    data = pack(doc, glb_arrays())
    broken = json.loads(data[20 : 20 + int.from_bytes(data[12:16], "little")])
    broken["accessors"][0]["count"] = 30  # past the end of its bufferView
    assert glb_found(rg.check_glb_accessors, pack(broken, glb_arrays())) == [
        ("ganhead:GlbAccessors.OutOfBounds", E, "/accessors/0")
    ]
    assert glb_found(rg.check_glb_accessors, pack(doc, glb_arrays())) == []


def test_glb_skin() -> None:
    arrays = glb_arrays()
    doc = glb_json(arrays)
    wrong = json.loads(json.dumps(doc))
    wrong["nodes"][2]["name"] = "mandible"
    assert glb_found(rg.check_glb_skin, pack(wrong, arrays)) == [("ganhead:GlbSkin.WrongJointNames", E, "/skins/0")]
    wrong["skins"][0]["joints"] = [0, 1, 2, 3]
    assert glb_found(rg.check_glb_skin, pack(wrong, arrays)) == [("ganhead:GlbSkin.WrongJointCount", E, "/skins/0")]
    arrays["JOINTS_0"][0, 0] = 6
    site = "/meshes/0/primitives/0"
    assert glb_found(rg.check_glb_skin, pack(doc, arrays)) == [("ganhead:GlbSkin.JointIndexOutOfRange", E, site)]
    arrays = glb_arrays()
    arrays["WEIGHTS_0"][2] = [0.5, 0.3, 0, 0]
    assert glb_found(rg.check_glb_skin, pack(doc, arrays)) == [("ganhead:GlbSkin.WeightSumNotOne", E, site)]
    no_skin = json.loads(json.dumps(doc))
    del no_skin["skins"]
    del no_skin["nodes"][5]["skin"]
    assert glb_found(rg.check_glb_skin, pack(no_skin, glb_arrays())) == [("ganhead:GlbSkin.MissingSkin", E, "/skins")]
    assert glb_found(rg.check_glb_skin, pack(doc, glb_arrays())) == []


def test_glb_morph_targets() -> None:
    arrays = glb_arrays()
    doc = glb_json(arrays)
    unnamed = json.loads(json.dumps(doc))
    del unnamed["meshes"][0]["extras"]
    assert glb_found(rg.check_glb_morph_targets, pack(unnamed, arrays)) == [
        ("ganhead:GlbMorphTargets.MissingTargetNames", E, "/meshes/0")
    ]
    extra = json.loads(json.dumps(doc))
    extra["meshes"][0]["extras"]["targetNames"] = ["exp_00_pos", "exp_00_neg"]
    assert glb_found(rg.check_glb_morph_targets, pack(extra, arrays)) == [
        ("ganhead:GlbMorphTargets.TargetCountMismatch", E, "/meshes/0")
    ]
    odd = json.loads(json.dumps(doc))
    odd["meshes"][0]["extras"]["targetNames"] = ["Key 1"]
    assert glb_found(rg.check_glb_morph_targets, pack(odd, arrays)) == [
        ("ganhead:GlbMorphTargets.UnknownTargetName", W, "/meshes/0")
    ]
    assert glb_found(rg.check_glb_morph_targets, pack(doc, arrays)) == []


def test_glb_split_weights_in_range() -> None:
    arrays = glb_arrays()
    doc = glb_json(arrays)
    arrays["morph_weights"][1] = 1.3
    assert glb_found(rg.check_glb_split_weights, pack(doc, arrays)) == [
        ("ganhead:GlbSplitWeightsInRange.WeightOutOfRange", E, "/animations/0/channels/0")
    ]
    signed = json.loads(json.dumps(doc))
    signed["asset"]["extras"]["ganhead"]["blendshapeWeightMode"] = "signed"
    assert glb_found(rg.check_glb_split_weights, pack(signed, arrays)) == []
    assert glb_found(rg.check_glb_split_weights, pack(doc, glb_arrays())) == []
