"""The smallest assets the rules can judge, built in memory.

`avatar_stage` is a tiny stage that follows the exporter layout and passes every rule: a
tetrahedron "head" (4 points, 4 triangles) bound to the 5 FLAME joints, three blendshapes
(``exp_00_pos``/``exp_00_neg`` and ``jawOpen``), an indexed faceVarying ``st`` and a split-mode
animation of two frames. Tests break one thing, check the one issue, then put it back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

from pipeline.validation.context import UsdAsset, ValidationOptions
from pipeline.validation.issue import Issue
from pipeline.validation.registry import AppliesTo, Rule

DISPLAY = "mem.usda"
ROOT = "/toy"
MESH = "/toy/Geom/Head"
SKEL = "/toy/Skel"
ANIM = "/toy/Skel/Anim"
JOINTS = ["root", "root/neck", "root/neck/jaw", "root/neck/left_eye", "root/neck/right_eye"]
JOINT_POS = np.array([[0, 0, 0], [0, 0.06, 0], [0, 0.09, 0.03], [0.032, 0.13, 0.07], [-0.032, 0.13, 0.07]])
PARENTS = [-1, 0, 1, 1, 1]
POINTS = np.array([[0.0, 0.05, 0.1], [0.08, 0.05, 0.0], [-0.08, 0.05, 0.0], [0.0, 0.15, 0.02]], np.float32)
FACES = [0, 2, 1, 0, 1, 3, 1, 2, 3, 2, 0, 3]
SHAPES = ["exp_00_pos", "exp_00_neg", "jawOpen"]
SCALES = [3.0, -3.0, 1.0]


def _translate(t: np.ndarray) -> Gf.Matrix4d:
    return Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(*map(float, t)))


def avatar_stage(animated: bool = True, lod_variants: bool = True) -> Usd.Stage:
    """A minimal in-memory avatar that passes every rule (an untextured material: see `textured_stage`).

    Its ``LOD`` variant set has one empty variant ``lod0``; the geometry is authored outside it so
    tests can edit it directly.
    """
    stage = Usd.Stage.CreateInMemory("mem.usda")
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdSkel.Root.Define(stage, ROOT).GetPrim()
    stage.SetDefaultPrim(root)
    model = Usd.ModelAPI(root)
    model.SetKind(Kind.Tokens.component)
    model.SetAssetInfo({"name": "toy", "identifier": Sdf.AssetPath("mem.usda"), "version": "1"})
    if lod_variants:
        lods = root.GetVariantSets().AddVariantSet("LOD")  # one empty variant: the geometry sits outside it
        lods.AddVariant("lod0")
        lods.SetVariantSelection("lod0")
    for name, type_name, value in (
        ("ganhead:source", Sdf.ValueTypeNames.String, "toy"),
        ("ganhead:seed", Sdf.ValueTypeNames.Int64, 0),
        ("ganhead:latentHash", Sdf.ValueTypeNames.String, "0" * 16),
        ("ganhead:betas", Sdf.ValueTypeNames.FloatArray, Vt.FloatArray([0.0, 0.0])),
        ("ganhead:modelHash", Sdf.ValueTypeNames.String, "toy"),
        ("ganhead:blendshapeWeightMode", Sdf.ValueTypeNames.Token, "split"),
        ("ganhead:lodFaceBudgets", Sdf.ValueTypeNames.IntArray, Vt.IntArray([100])),
        ("ganhead:blendshapeMinOffset", Sdf.ValueTypeNames.Float, 0.0),
    ):
        root.CreateAttribute(name, type_name, custom=False).Set(value)

    skel = UsdSkel.Skeleton.Define(stage, SKEL)
    skel.CreateJointsAttr(JOINTS)
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray([_translate(p) for p in JOINT_POS]))
    rest = [_translate(p - (JOINT_POS[q] if q >= 0 else 0)) for p, q in zip(JOINT_POS, PARENTS, strict=True)]
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))

    UsdGeom.Scope.Define(stage, "/toy/Geom")
    mesh = UsdGeom.Mesh.Define(stage, MESH)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(POINTS))
    mesh.CreateFaceVertexCountsAttr([3, 3, 3, 3])
    mesh.CreateFaceVertexIndicesAttr(FACES)
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    tri = POINTS.astype(np.float64)[np.asarray(FACES).reshape(-1, 3)]
    normals = np.zeros((len(POINTS), 3))
    for k in range(3):  # area-weighted, as the exporter writes them (ganhead:NormalsMatchGeometry)
        np.add.at(
            normals, np.asarray(FACES).reshape(-1, 3)[:, k], np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        )
    normals = (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)
    mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray([(0.1, 0.1), (0.9, 0.1), (0.5, 0.9), (0.5, 0.5)]))
    st.SetIndices(Vt.IntArray([0, 1, 2, 0, 2, 3, 1, 2, 3, 2, 0, 3]))

    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    ji = np.array([[2, 1, 0, 3], [1, 0, 2, 3], [1, 0, 2, 4], [1, 3, 4, 0]], np.int32)
    jw = np.array([[0.6, 0.3, 0.1, 0.0], [0.7, 0.2, 0.1, 0.0], [0.7, 0.2, 0.1, 0.0], [0.4, 0.3, 0.2, 0.1]], np.float32)
    binding.CreateJointIndicesPrimvar(False, 4).Set(Vt.IntArray.FromNumpy(ji.ravel()))
    binding.CreateJointWeightsPrimvar(False, 4).Set(Vt.FloatArray.FromNumpy(jw.ravel()))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    targets = []
    for name, direction in zip(SHAPES, ([0, 0.004, 0], [0, -0.004, 0], [0, -0.01, 0]), strict=True):
        shape = UsdSkel.BlendShape.Define(stage, f"{MESH}/{name}")
        shape.CreateOffsetsAttr(Vt.Vec3fArray([Gf.Vec3f(*direction), Gf.Vec3f(*direction)]))
        shape.CreatePointIndicesAttr(Vt.IntArray([0, 1]))
        targets.append(shape.GetPath())
    binding.CreateBlendShapesAttr(SHAPES)
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    mesh.GetPrim().CreateAttribute("ganhead:blendshapeScales", Sdf.ValueTypeNames.FloatArray).Set(Vt.FloatArray(SCALES))
    plain = UsdShade.Material.Define(stage, "/toy/Looks/Plain")
    surface = UsdShade.Shader.Define(stage, "/toy/Looks/Plain/surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    plain.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(plain)

    if animated:
        anim = UsdSkel.Animation.Define(stage, ANIM)
        anim.CreateJointsAttr(JOINTS)
        anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, m.ExtractTranslation())) for m in rest]))
        anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 5))
        rotations = anim.CreateRotationsAttr()
        weights = anim.CreateBlendShapeWeightsAttr()
        anim.CreateBlendShapesAttr(SHAPES)
        for frame, jaw in ((1.0, 0.0), (2.0, 0.2)):
            quats = [Gf.Quatf(1, 0, 0, 0)] * 5
            quats[2] = Gf.Quatf(float(np.cos(jaw / 2)), float(np.sin(jaw / 2)), 0, 0)
            rotations.Set(Vt.QuatfArray(quats), frame)
            weights.Set(Vt.FloatArray([0.5 * frame - 0.5, 0.0, 0.3]), frame)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        stage.SetStartTimeCode(1)
        stage.SetEndTimeCode(2)
        stage.SetTimeCodesPerSecond(24)
        stage.SetFramesPerSecond(24)
    return stage


def textured_stage(texture: Path | str) -> Usd.Stage:
    """A stage with one Material whose UsdUVTexture reads ``texture`` (path as authored)."""
    stage = Usd.Stage.CreateInMemory("mem.usda")
    material = UsdShade.Material.Define(stage, "/toy/Looks/Skin")
    shader = UsdShade.Shader.Define(stage, "/toy/Looks/Skin/albedo")
    shader.CreateIdAttr("UsdUVTexture")
    shader.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(str(texture)))
    shader.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    del material
    return stage


def asset_of(stage: Usd.Stage, budgets: dict[str, int] | None = None, variant: str | None = None) -> UsdAsset:
    """The `UsdAsset` a rule sees for an in-memory ``stage``."""
    return UsdAsset(
        path=Path(DISPLAY),
        display=DISPLAY,
        stage=stage,
        variant=variant,
        options=ValidationOptions(budgets=dict(budgets or {})),
    )


def run_rule(rule: Rule, stage: Usd.Stage, **kwargs) -> list[Issue]:
    """Issues of one rule over ``stage``, on every prim it applies to."""
    asset = asset_of(stage, **kwargs)
    if rule.applies_to in (AppliesTo.USD_FILE, AppliesTo.USD_STAGE):
        return rule(asset)
    types = [Usd.SchemaRegistry.GetTypeFromName(t) for t in rule.prim_types]
    issues: list[Issue] = []
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if any(prim.IsA(t) for t in types):
            issues += rule(asset, prim)
    return issues


def ids(issues: list[Issue]) -> list[str]:
    """The identifiers, for compact assertions."""
    return [i.identifier for i in issues]
