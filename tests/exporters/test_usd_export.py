"""The USD exporter: layout, formats, validators, schema metadata and UsdSkel ≡ numpy LBS."""

from __future__ import annotations

import filecmp
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdSkel, UsdUtils, UsdValidation

from exporters.usd import export_usd
from exporters.usd.metadata import SCHEMA_NAME, read_avatar_metadata
from exporters.usd.skel_eval import usdskel_points
from pipeline.animation.sequence import FlameSequence
from pipeline.asset_names import EXPRESSION_NAMES
from pipeline.errors import UserError
from pipeline.geometry.skinning import skin_lod
from pipeline.testing.toy_asset import toy_asset

REPO = Path(__file__).resolve().parents[2]
JOINTS = ["root", "root/neck", "root/neck/jaw", "root/neck/left_eye", "root/neck/right_eye"]


def usdchecker(stage: Usd.Stage, usdz: bool = False) -> list[str]:
    """What ``usdchecker --useNewValidationFramework [--arkit]`` reports, as 'Name: message' lines."""
    reg = UsdValidation.ValidationRegistry()
    names = [m.name for m in reg.GetAllValidatorMetadata() if usdz or "UsdzValidators" not in m.GetKeywords()]
    ctx = UsdValidation.ValidationContext(reg.GetOrLoadValidatorsByName(names))
    return [f"{e.GetName()}: {e.GetMessage()}" for e in ctx.Validate(stage)]


@pytest.fixture(scope="module")
def asset(tmp_path_factory):
    return toy_asset(tmp_path_factory.mktemp("tex"), lod_subdivisions=(3, 2, 1))


@pytest.fixture(scope="module")
def usda(asset, tmp_path_factory) -> Path:
    return export_usd(asset, tmp_path_factory.mktemp("out") / "toy.usda")


def test_stage_metadata_and_skel_root(usda):
    stage = Usd.Stage.Open(str(usda))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    root = stage.GetDefaultPrim()
    assert root.GetPath() == Sdf.Path("/toy") and root.IsA(UsdSkel.Root)
    model = Usd.ModelAPI(root)
    assert model.GetKind() == "component"
    assert model.GetAssetName() == "toy" and model.GetAssetVersion()
    assert model.GetAssetIdentifier().path


def test_skeleton_and_skin_binding(usda, asset):
    stage = Usd.Stage.Open(str(usda))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/toy/Skel"))
    assert list(skel.GetJointsAttr().Get()) == JOINTS
    bind = np.array([np.array(m) for m in skel.GetBindTransformsAttr().Get()])
    np.testing.assert_allclose(np.transpose(bind, (0, 2, 1)), asset.skeleton.bind_transforms)
    mesh = stage.GetPrimAtPath("/toy/Geom/Head")
    assert mesh.IsA(UsdGeom.Mesh)
    assert UsdGeom.Mesh(mesh).GetSubdivisionSchemeAttr().Get() == "none"
    assert UsdGeom.Mesh(mesh).GetOrientationAttr().Get() == "rightHanded"
    binding = UsdSkel.BindingAPI(mesh)
    assert mesh.HasAPI(UsdSkel.BindingAPI) and mesh.HasAPI(UsdShade.MaterialBindingAPI)
    assert binding.GetSkeletonRel().GetTargets() == [Sdf.Path("/toy/Skel")]
    ji, jw = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
    assert ji.GetElementSize() == 4 and jw.GetElementSize() == 4
    assert ji.GetInterpolation() == "vertex" and jw.GetInterpolation() == "vertex"
    n = len(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
    weights = np.asarray(jw.Get()).reshape(n, 4)
    indices = np.asarray(ji.Get()).reshape(n, 4)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-6)
    assert np.all(np.diff(weights, axis=1) <= 0) and indices.max() < 5 and indices.min() >= 0
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    assert st.GetInterpolation() == "faceVarying" and st.IsIndexed()
    assert len(st.GetIndices()) == 3 * len(UsdGeom.Mesh(mesh).GetFaceVertexCountsAttr().Get())


def test_every_blendshape_target_exists_with_matching_sizes(usda, asset):
    stage = Usd.Stage.Open(str(usda))
    mesh = stage.GetPrimAtPath("/toy/Geom/Head")
    binding = UsdSkel.BindingAPI(mesh)
    names = list(binding.GetBlendShapesAttr().Get())
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert len(names) == len(targets) == 2 * 3 + 1 + 1  # 3 exp split, pose_00_neg (a diagonal entry), jawOpen
    assert [t.name for t in targets] == names
    n_points = len(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
    for target in targets:
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
        assert shape, target
        offsets, indices = shape.GetOffsetsAttr().Get(), shape.GetPointIndicesAttr().Get()
        assert len(offsets) == len(indices) > 0
        assert max(indices) < n_points
    scales = list(mesh.GetAttribute("ganhead:blendshapeScales").Get())
    assert len(scales) == len(names)
    assert scales[names.index("jawOpen")] == 1.0 and scales[names.index("exp_00_neg")] < 0


def test_material_textures_resolve(usda):
    stage = Usd.Stage.Open(str(usda))
    mesh = stage.GetPrimAtPath("/toy/Geom/Head")
    material, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()
    assert material.GetPath() == Sdf.Path("/toy/Looks/Skin")
    assert material.GetInput("frame:stPrimvarName").Get() == "st"
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    for input_name, space in (("diffuseColor", "sRGB"), ("normal", "raw")):
        source = surface.GetInput(input_name).GetConnectedSources()[0][0].source
        tex = UsdShade.Shader(source.GetPrim())
        assert tex.GetIdAttr().Get() == "UsdUVTexture"
        assert tex.GetInput("sourceColorSpace").Get() == space
        file = tex.GetInput("file").Get()
        assert file.path.startswith("./textures/")
        assert file.resolvedPath and Path(file.resolvedPath).is_file()
        if input_name == "normal":
            assert tuple(tex.GetInput("scale").Get()) == (2, 2, 2, 1)
            assert tuple(tex.GetInput("bias").Get()) == (-1, -1, -1, 0)


def test_lod_variants_switch_the_mesh_and_all_validate(usda, asset):
    stage = Usd.Stage.Open(str(usda))
    root = stage.GetDefaultPrim()
    vset = root.GetVariantSets().GetVariantSet("LOD")
    assert vset.GetVariantNames() == ["lod0", "lod1", "lod2"] and vset.GetVariantSelection() == "lod0"
    stage.SetEditTarget(stage.GetSessionLayer())
    for lod in asset.lods:
        vset.SetVariantSelection(lod.name)
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/toy/Geom/Head"))
        assert len(mesh.GetPointsAttr().Get()) == lod.n_points
        file = UsdShade.Shader(stage.GetPrimAtPath("/toy/Looks/Skin/albedoTex")).GetInput("file").Get()
        assert file.path == f"./textures/toy_{lod.name}_albedo.png" and Path(file.resolvedPath).is_file()
        assert usdchecker(stage) == []


def test_metadata_is_plain_custom_attributes_listed_in_custom_data(usda, asset):
    """No unregistered API schema: any tool reads the ganhead:* attributes; customData lists them."""
    stage = Usd.Stage.Open(str(usda))
    root = stage.GetDefaultPrim()
    assert SCHEMA_NAME not in (root.GetMetadata("apiSchemas") or Sdf.TokenListOp()).GetAddedOrExplicitItems()
    assert not root.HasAPI(SCHEMA_NAME)
    assert root.GetAttribute("ganhead:seed").IsCustom()
    assert root.GetAttribute("ganhead:seed").GetTypeName() == Sdf.ValueTypeNames.Int64
    info = root.GetCustomDataByKey("ganhead")
    assert info["metadata"] == "ganhead-avatar/2"
    assert {"ganhead:betas", "ganhead:seed", "ganhead:blendshapeMinOffset"} <= set(info["attributes"])
    meta = read_avatar_metadata(root)
    assert meta["source"] == "toy" and meta["seed"] == 0 and meta["modelHash"] == "toy"
    assert meta["latentHash"] == "0" * 16 and meta["betas"] == [0.0] * 4
    assert meta["blendshapeWeightMode"] == "split"
    assert len(meta["arkitNames"]) == 52 and len(meta["arkitToPose"]) == 52 * 15


def test_schema_package_copy_matches_source_and_loads_in_a_fresh_process():
    for name in ("plugInfo.json", "generatedSchema.usda"):
        assert filecmp.cmp(REPO / "schemas" / "usd" / name, REPO / "exporters" / "usd" / "schema" / name, shallow=False)
    code = (
        "import exporters.usd; from pxr import Usd; "
        "d = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('GanheadAvatarAPI'); "
        "print(sorted(d.GetPropertyNames()) if d else 'missing')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert "ganhead:blendshapeWeightMode" in out.stdout, out.stderr


@pytest.mark.parametrize("ext", ["usda", "usdc", "usdz"])
def test_formats_open_and_pass_usdchecker(asset, tmp_path, ext):
    path = export_usd(asset, tmp_path / f"toy.{ext}")
    assert path.is_file() and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    stage = Usd.Stage.Open(str(path))
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/toy")
    assert len(UsdGeom.Mesh(stage.GetPrimAtPath("/toy/Geom/Head")).GetPointsAttr().Get()) == asset.lods[0].n_points
    assert usdchecker(stage, usdz=ext == "usdz") == []
    if ext == "usdz":
        names = zipfile.ZipFile(path).namelist()
        assert names[0].endswith(".usdc") and "textures/toy_lod0_normal.png" in names
    else:
        assert (tmp_path / "textures" / "toy_lod0_albedo.png").is_file()
    with pytest.raises(UserError, match="does not match"):
        export_usd(asset, tmp_path / "x.usda", fmt="usdc")


def test_export_is_deterministic(asset, tmp_path):
    a = export_usd(asset, tmp_path / "a" / "toy.usda")
    b = export_usd(asset, tmp_path / "b" / "toy.usda")
    assert a.read_bytes() == b.read_bytes()
    assert filecmp.cmp(
        tmp_path / "a/textures/toy_lod1_albedo.png", tmp_path / "b/textures/toy_lod1_albedo.png", shallow=False
    )


@pytest.mark.parametrize("mode", ["split", "signed"])
def test_usdskel_skinning_equals_numpy_lbs(asset, tmp_path, mode):
    rng = np.random.default_rng(5)
    frames = 5
    pose = rng.normal(0.0, 0.35, (frames, 15))
    pose[0] = 0.0
    expr = rng.normal(0.0, 1.2, (frames, len(EXPRESSION_NAMES)))
    expr[2] = 0.0  # one pose-only frame
    pose[3] = 0.0  # one expression-only frame
    pose[3, 6] = 0.4  # … with the jaw open
    seq = FlameSequence(pose, expr, 24.0)
    path = export_usd(asset, tmp_path / "anim.usdc", blendshape_weights=mode, animation=seq, min_offset=0.0)
    stage = Usd.Stage.Open(str(path))
    assert stage.GetStartTimeCode() == 1 and stage.GetEndTimeCode() == frames
    assert stage.GetTimeCodesPerSecond() == 24
    worst = 0.0
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    for f in range(frames):
        usd_points = usdskel_points(stage, 1 + f)["/toy/Geom/Head"]
        ours = skin_lod(asset.lods[0], asset.skeleton, pose[f], expr[f])
        worst = max(worst, float(np.abs(usd_points - ours).max()))
        if f:
            assert np.abs(ours - asset.lods[0].points).max() > 1e-3  # the pose really deforms
    assert worst < 1e-5, worst
    assert [d.msg for d in delegate.TakeUncoalescedDiagnostics()] == []


def test_bad_assets_give_one_line_user_errors(asset, tmp_path):
    lod = asset.lods[0]
    good = lod.joint_weights
    lod.joint_weights = good * 2.0
    try:
        with pytest.raises(UserError) as err:
            export_usd(asset, tmp_path / "bad.usda")
    finally:
        lod.joint_weights = good
    assert "lods[0] (lod0).joint_weights" in err.value.message and "\n" not in err.value.message
    with pytest.raises(UserError, match="extension"):
        export_usd(asset, tmp_path / "bad.obj")
    with pytest.raises(UserError, match="blendshape_weights"):
        export_usd(asset, tmp_path / "bad.usda", blendshape_weights="clamped")
    assert not (tmp_path / "bad.usda").exists()
