"""Stage- and geometry-level rules for exported USD avatars (file, stage, Mesh prims).

The layout they check is the exporter contract: defaultPrim SkelRoot ``/<AssetId>`` (kind
component, ``GanheadAvatarAPI`` metadata, ``LOD`` variant set), Y up, metres, triangle meshes with
``subdivisionScheme = none`` and an indexed faceVarying ``st`` in [0, 1].
"""

from __future__ import annotations

import math
import re

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdSkel

from pipeline.validation.context import LOD_VARIANT_SET, Diagnostic, UsdAsset, capture_diagnostics
from pipeline.validation.issue import Issue
from pipeline.validation.rule_spec import AppliesTo, rule
from pipeline.validation.skinning import SkinTarget, deform, skin_targets, structure_sound

STAGE_OPENS = "ganhead:StageOpens"
NO_TF_DIAGNOSTICS = "ganhead:NoTfDiagnostics"
STAGE_METADATA = "ganhead:StageMetadata"
SKEL_ROOT = "ganhead:SkelRootPresent"
AVATAR_METADATA = "ganhead:AvatarMetadata"
LOD_VARIANTS = "ganhead:LodVariants"
FINITE_VALUES = "ganhead:FiniteValues"
MESH_TOPOLOGY = "ganhead:MeshTopology"
SUBDIVISION = "ganhead:SubdivisionNone"
ST_PRIMVAR = "ganhead:StPrimvarLayout"
UVS_IN_RANGE = "ganhead:UVsInRange"
TRIANGLE_BUDGET = "ganhead:TriangleBudget"

AVATAR_API = "GanheadAvatarAPI"
REQUIRED_METADATA = ("ganhead:source", "ganhead:latentHash", "ganhead:betas", "ganhead:modelHash")
UV_TOLERANCE = 1e-6
_LOD_NAME = re.compile(r"^lod(\d+)$")


@rule(
    name=STAGE_OPENS,
    doc="The file opens as a USD stage (every layer and package member it needs is readable).",
    keywords={"usd", "ci"},
    applies_to=AppliesTo.USD_FILE,
)
def check_stage_opens(asset: UsdAsset) -> list[Issue]:
    if asset.open_error is None:
        return []
    return [asset.issue(STAGE_OPENS, "CannotOpen", None, f"does not open as a USD stage: {asset.open_error}")]


def _skinning_diagnostics(asset: UsdAsset) -> list[Issue]:
    """Skin every mesh at rest and at every animation sample, collecting Tf diagnostics per mesh.

    Meshes whose influences or blendshapes are structurally broken are not skinned, and what
    UsdSkel says while binding them is not repeated: the rule owning that fact (for example
    ``ganhead:JointIndicesInRange``) reports it, once.
    """
    issues: list[Issue] = []
    diags: list[Diagnostic] = []
    with capture_diagnostics(diags):
        targets, _ = skin_targets(asset.stage)
    sound = [t for t in targets if structure_sound(t.prim)]
    if len(sound) == len(targets):
        issues += _diagnostic_issues(asset, diags, asset.root())
    for target in sound:
        diags = []
        with capture_diagnostics(diags):
            _skin_all_samples(target)
        issues += _diagnostic_issues(asset, diags, target.prim)
    return issues


def _skin_all_samples(target: SkinTarget) -> None:
    points = UsdGeom.Mesh(target.prim).GetPointsAttr().Get()
    if points is None:
        return
    rest = np.asarray(points, dtype=np.float64)
    target.skinning_query.ComputeJointInfluences(Usd.TimeCode.Default())
    anim = target.skel_query.GetAnimQuery()
    times: list[float] = []
    if anim:
        times = sorted(set(anim.GetJointTransformTimeSamples()) | set(anim.GetBlendShapeWeightTimeSamples()))
    for t in [Usd.TimeCode.Default()] + [Usd.TimeCode(x) for x in times]:
        xforms = target.skel_query.ComputeSkinningTransforms(t)
        weights = None
        mapper = target.skinning_query.GetBlendShapeMapper()
        if anim and mapper is not None and target.skinning_query.HasBlendShapes():
            anim_w = anim.ComputeBlendShapeWeights(t)
            if anim_w is not None:
                weights = np.asarray(mapper.Remap(anim_w), dtype=np.float32)
        if xforms is None or len(xforms) == 0:
            return
        deform(target, rest, np.asarray(xforms), weights, t)


def _diagnostic_issues(asset: UsdAsset, diags: list[Diagnostic], where: Usd.Prim | None) -> list[Issue]:
    out = []
    for d in diags:
        if d.kind == "status":
            continue
        error = "TfError" if d.kind == "error" else "TfWarning"
        out.append(asset.issue(NO_TF_DIAGNOSTICS, error, where, f"Tf {d.kind}: {d.message}"))
    return out


@rule(
    name=NO_TF_DIAGNOSTICS,
    doc="No Tf warning or error is raised while the stage composes (every LOD variant) or while "
    "UsdSkel binds and skins each mesh at rest and at every animation sample.",
    keywords={"usd", "skel", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_no_tf_diagnostics(asset: UsdAsset) -> list[Issue]:
    issues = _diagnostic_issues(asset, asset.diagnostics, None)
    return issues + _skinning_diagnostics(asset)


@rule(
    name=STAGE_METADATA,
    doc="The stage is Y or Z up in metres (upAxis Y or Z, metersPerUnit 1) and, when animated, declares its time "
    "range with "
    "timeCodesPerSecond equal to framesPerSecond.",
    keywords={"usd", "blender", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_stage_metadata(asset: UsdAsset) -> list[Issue]:
    stage = asset.stage
    issues: list[Issue] = []
    if stage.HasAuthoredMetadata("upAxis") and UsdGeom.GetStageUpAxis(stage) not in (
        UsdGeom.Tokens.y,
        UsdGeom.Tokens.z,
    ):
        issues.append(
            asset.issue(
                STAGE_METADATA, "UpAxisNotYOrZ", None, f"upAxis is {UsdGeom.GetStageUpAxis(stage)}, expected Y or Z"
            )
        )
    if stage.HasAuthoredMetadata("metersPerUnit") and not math.isclose(
        UsdGeom.GetStageMetersPerUnit(stage), 1.0, rel_tol=1e-9
    ):
        issues.append(
            asset.issue(
                STAGE_METADATA,
                "MetersPerUnitNotOne",
                None,
                f"metersPerUnit is {UsdGeom.GetStageMetersPerUnit(stage)}, expected 1 (metres)",
            )
        )
    animated = any(
        p.IsA(UsdSkel.Animation) and any(a.GetNumTimeSamples() for a in p.GetAttributes())
        for p in stage.Traverse(Usd.TraverseInstanceProxies())
    )
    if animated:
        if not (stage.HasAuthoredTimeCodeRange()):
            issues.append(
                asset.issue(
                    STAGE_METADATA,
                    "MissingTimeRange",
                    None,
                    "the stage is animated but startTimeCode/endTimeCode are not authored",
                )
            )
        tcps, fps = stage.GetTimeCodesPerSecond(), stage.GetFramesPerSecond()
        if not math.isclose(tcps, fps):
            issues.append(
                asset.issue(
                    STAGE_METADATA,
                    "TimeCodesPerSecondMismatch",
                    None,
                    f"timeCodesPerSecond is {tcps} but framesPerSecond is {fps}; expected both = the animation fps",
                )
            )
    return issues


@rule(
    name=SKEL_ROOT,
    doc="The defaultPrim exists, is a SkelRoot and has kind component.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_skel_root_present(asset: UsdAsset) -> list[Issue]:
    root = asset.root()
    if root is None:
        return [asset.issue(SKEL_ROOT, "MissingDefaultPrim", None, "the stage has no valid defaultPrim")]
    issues: list[Issue] = []
    if not root.IsA(UsdSkel.Root):
        issues.append(
            asset.issue(
                SKEL_ROOT,
                "NotSkelRoot",
                root,
                f"defaultPrim is a {root.GetTypeName() or 'typeless prim'}, expected SkelRoot",
            )
        )
    kind = Usd.ModelAPI(root).GetKind()
    if kind != Kind.Tokens.component:
        issues.append(asset.issue(SKEL_ROOT, "WrongKind", root, f"kind is {kind or 'unset'!r}, expected 'component'"))
    return issues


def applied_schemas(prim: Usd.Prim) -> list[str]:
    """Every applied API schema name in the composed ``apiSchemas`` list, known to usd-core or not."""
    op = prim.GetMetadata("apiSchemas")
    return [str(x) for x in op.ApplyOperations([])] if op is not None else []


@rule(
    name=AVATAR_METADATA,
    doc="The SkelRoot carries assetInfo (name, identifier, version) and the ganhead:* avatar attributes "
    "(source, seed or scan, latent hash, betas, model hash), and applies no GanheadAvatarAPI (a schema only "
    "this package registers, which other tools cannot resolve).",
    keywords={"usd", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_avatar_metadata(asset: UsdAsset) -> list[Issue]:
    root = asset.root()
    if root is None:
        return []
    issues: list[Issue] = []
    info = Usd.ModelAPI(root).GetAssetInfo() or {}
    missing_info = [k for k in ("name", "identifier", "version") if k not in info]
    if missing_info:
        issues.append(
            asset.issue(AVATAR_METADATA, "MissingAssetInfo", root, f"assetInfo lacks {', '.join(missing_info)}")
        )
    if AVATAR_API in applied_schemas(root):
        issues.append(
            asset.issue(
                AVATAR_METADATA,
                "UnregisteredAvatarAPI",
                root,
                f"apiSchemas names {AVATAR_API}, which tools without ganhead's plugin cannot resolve "
                "(GetAppliedSchemas() is empty there); the ganhead:* attributes need no schema",
            )
        )
    missing = [n for n in REQUIRED_METADATA if not root.GetAttribute(n).HasAuthoredValue()]
    if not any(root.GetAttribute(n).HasAuthoredValue() for n in ("ganhead:seed", "ganhead:scan")):
        missing.append("ganhead:seed or ganhead:scan")
    if missing:
        issues.append(
            asset.issue(AVATAR_METADATA, "MissingMetadata", root, f"avatar metadata lacks {', '.join(missing)}")
        )
    return issues


def lod_variant_set(root: Usd.Prim | None) -> Usd.VariantSet | None:
    """The root's ``LOD`` variant set, or None."""
    if root is None or not root.GetVariantSets().HasVariantSet(LOD_VARIANT_SET):
        return None
    return root.GetVariantSets().GetVariantSet(LOD_VARIANT_SET)


@rule(
    name=LOD_VARIANTS,
    doc="The SkelRoot has a 'LOD' variant set with variants lod0..lodN and lod0 selected.",
    keywords={"usd", "ci"},
    applies_to=AppliesTo.USD_FILE,
)
def check_lod_variants(asset: UsdAsset) -> list[Issue]:
    root = asset.root()
    if asset.stage is None or root is None:
        return []
    vset = lod_variant_set(root)
    if vset is None:
        return [asset.issue(LOD_VARIANTS, "MissingLodVariantSet", root, "no 'LOD' variant set on the defaultPrim")]
    names = list(vset.GetVariantNames())
    expected = [f"lod{i}" for i in range(len(names))]
    issues: list[Issue] = []
    if sorted(names, key=lambda n: (len(n), n)) != expected:
        issues.append(
            asset.issue(LOD_VARIANTS, "BadVariantNames", root, f"LOD variants are {names}, expected {expected}")
        )
    selection = vset.GetVariantSelection()
    if selection != "lod0":
        issues.append(
            asset.issue(
                LOD_VARIANTS, "DefaultSelectionNotLod0", root, f"LOD selection is {selection!r}, expected 'lod0'"
            )
        )
    return issues


def _float_values(value) -> np.ndarray | None:
    """The float data of an attribute value as a flat float64 array, or None for non-float types."""
    if value is None or isinstance(value, bool | int | str | Sdf.AssetPath):
        return None
    if isinstance(value, float):
        return np.array([value])
    if isinstance(value, Gf.Quatf | Gf.Quatd | Gf.Quath):
        return np.array([value.GetReal(), *value.GetImaginary()], dtype=np.float64)
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return None
    if arr.dtype.kind != "f":
        return None
    return arr.astype(np.float64, copy=False).reshape(-1)


@rule(
    name=FINITE_VALUES,
    doc="No authored floating-point value is NaN or infinite: points, normals, blendshape offsets, "
    "transforms, weights, metadata and every animation time sample.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_finite_values(asset: UsdAsset) -> list[Issue]:
    issues: list[Issue] = []
    for prim in asset.stage.Traverse(Usd.TraverseInstanceProxies()):
        for attr in prim.GetAuthoredAttributes():
            bad_times: list[str] = []
            count = 0
            samples = [Usd.TimeCode.Default()] + [Usd.TimeCode(t) for t in attr.GetTimeSamples()]
            for t in samples:
                values = _float_values(attr.Get(t))
                if values is None:
                    continue
                n_bad = int(values.size - np.count_nonzero(np.isfinite(values)))
                if n_bad:
                    count += n_bad
                    bad_times.append("default" if t.IsDefault() else f"{t.GetValue():g}")
            if bad_times:
                shown = ", ".join(bad_times[:5]) + (" ..." if len(bad_times) > 5 else "")
                issues.append(
                    asset.issue(
                        FINITE_VALUES,
                        "NonFiniteValue",
                        prim,
                        f"{attr.GetName()} holds {count} NaN/Inf value(s) at time {shown}",
                    )
                )
    return issues


def _mesh_arrays(prim: Usd.Prim) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    mesh = UsdGeom.Mesh(prim)
    points = mesh.GetPointsAttr().Get()
    counts = mesh.GetFaceVertexCountsAttr().Get()
    indices = mesh.GetFaceVertexIndicesAttr().Get()
    return (
        None if points is None else np.asarray(points, dtype=np.float64),
        np.zeros(0, np.int64) if counts is None else np.asarray(counts, dtype=np.int64),
        np.zeros(0, np.int64) if indices is None else np.asarray(indices, dtype=np.int64),
    )


@rule(
    name=MESH_TOPOLOGY,
    doc="Each mesh has points, face counts >= 3 that add up to its face-vertex indices, indices in "
    "range, right-handed orientation and vertex normals matching the point count.",
    keywords={"usd", "geom", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_mesh_topology(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    mesh = UsdGeom.Mesh(prim)
    points, counts, indices = _mesh_arrays(prim)
    issues: list[Issue] = []
    if points is None or len(points) == 0:
        return [asset.issue(MESH_TOPOLOGY, "NoPoints", prim, "the mesh has no points")]
    if counts.size and counts.min() < 3:
        issues.append(
            asset.issue(
                MESH_TOPOLOGY, "DegenerateFace", prim, f"{int((counts < 3).sum())} face(s) with fewer than 3 vertices"
            )
        )
    if int(counts.sum()) != len(indices):
        issues.append(
            asset.issue(
                MESH_TOPOLOGY,
                "CountsMismatch",
                prim,
                f"faceVertexCounts add up to {int(counts.sum())} but there are {len(indices)} faceVertexIndices",
            )
        )
    if indices.size and (indices.min() < 0 or indices.max() >= len(points)):
        bad = int(((indices < 0) | (indices >= len(points))).sum())
        issues.append(
            asset.issue(
                MESH_TOPOLOGY,
                "FaceIndexOutOfRange",
                prim,
                f"{bad} faceVertexIndices outside 0..{len(points) - 1} (max {int(indices.max())})",
            )
        )
    orientation = mesh.GetOrientationAttr().Get()
    if orientation != UsdGeom.Tokens.rightHanded:
        issues.append(
            asset.issue(MESH_TOPOLOGY, "LeftHanded", prim, f"orientation is {orientation}, expected rightHanded")
        )
    normals = mesh.GetNormalsAttr().Get()
    if normals is not None:
        interp = mesh.GetNormalsInterpolation()
        expected = {
            UsdGeom.Tokens.vertex: len(points),
            UsdGeom.Tokens.varying: len(points),
            UsdGeom.Tokens.faceVarying: len(indices),
            UsdGeom.Tokens.uniform: len(counts),
            UsdGeom.Tokens.constant: 1,
        }.get(interp)
        if expected is not None and len(normals) != expected:
            issues.append(
                asset.issue(
                    MESH_TOPOLOGY,
                    "NormalsCountMismatch",
                    prim,
                    f"{len(normals)} {interp} normals, expected {expected}",
                )
            )
    return issues


@rule(
    name=SUBDIVISION,
    doc="Each mesh's subdivisionScheme is 'none' (the USD default catmullClark makes DCCs subdivide the head).",
    keywords={"usd", "geom", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_subdivision_none(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    attr = UsdGeom.Mesh(prim).GetSubdivisionSchemeAttr()
    scheme = attr.Get()
    if scheme == UsdGeom.Tokens.none:
        return []
    default = "" if attr.HasAuthoredValue() else " (unauthored: the USD default)"
    return [asset.issue(SUBDIVISION, "NotNone", prim, f"subdivisionScheme is {scheme}{default}, expected none")]


@rule(
    name=ST_PRIMVAR,
    doc="Each mesh's primvars:st exists as texCoord2f[], faceVarying and indexed, with one in-range index "
    "per face corner.",
    keywords={"usd", "geom", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_st_primvar(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
    if not primvar or not primvar.HasAuthoredValue():
        return [asset.issue(ST_PRIMVAR, "MissingSt", prim, "the mesh has no primvars:st")]
    issues: list[Issue] = []
    type_name = primvar.GetTypeName()
    if type_name not in (Sdf.ValueTypeNames.TexCoord2fArray, Sdf.ValueTypeNames.Float2Array):
        issues.append(asset.issue(ST_PRIMVAR, "WrongType", prim, f"primvars:st is {type_name}, expected texCoord2f[]"))
    interp = primvar.GetInterpolation()
    if interp != UsdGeom.Tokens.faceVarying:
        issues.append(asset.issue(ST_PRIMVAR, "NotFaceVarying", prim, f"primvars:st is {interp}, expected faceVarying"))
    if not primvar.IsIndexed():
        issues.append(asset.issue(ST_PRIMVAR, "NotIndexed", prim, "primvars:st has no indices, expected indexed"))
        return issues
    values = primvar.Get()
    n_values = 0 if values is None else len(values)
    idx = np.asarray(primvar.GetIndices(), dtype=np.int64)
    _, counts, _ = _mesh_arrays(prim)
    if interp == UsdGeom.Tokens.faceVarying and len(idx) != int(counts.sum()):
        issues.append(
            asset.issue(
                ST_PRIMVAR,
                "IndexCountMismatch",
                prim,
                f"{len(idx)} st indices for {int(counts.sum())} face corners",
            )
        )
    if idx.size and (idx.min() < 0 or idx.max() >= n_values):
        issues.append(
            asset.issue(
                ST_PRIMVAR,
                "IndexOutOfRange",
                prim,
                f"st indices reach {int(idx.max())} (min {int(idx.min())}) but there are {n_values} values",
            )
        )
    return issues


@rule(
    name=UVS_IN_RANGE,
    doc="Every texture coordinate in primvars:st lies in [0, 1].",
    keywords={"usd", "geom", "blender", "gltf", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_uvs_in_range(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
    values = primvar.Get() if primvar else None
    if values is None or len(values) == 0:
        return []
    uv = np.asarray(values, dtype=np.float64).reshape(-1, 2)
    finite = np.isfinite(uv).all(axis=1)
    uv = uv[finite]
    bad = (uv < -UV_TOLERANCE) | (uv > 1 + UV_TOLERANCE)
    if not bad.any():
        return []
    rows = np.nonzero(bad.any(axis=1))[0]
    worst = uv[rows[0]]
    return [
        asset.issue(
            UVS_IN_RANGE,
            "OutOfRange",
            prim,
            f"{len(rows)} st value(s) outside [0, 1] (e.g. ({worst[0]:g}, {worst[1]:g}))",
        )
    ]


def _triangles(stage_root: Usd.Prim) -> int:
    total = 0
    for prim in Usd.PrimRange(stage_root, Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdGeom.Mesh):
            counts = UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get()
            if counts is not None:
                total += int(np.maximum(np.asarray(counts, dtype=np.int64) - 2, 0).sum())
    return total


@rule(
    name=TRIANGLE_BUDGET,
    doc="Each LOD's triangle count stays within its budget (from --budget, else the asset's ganhead:lodFaceBudgets).",
    keywords={"usd", "geom", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_triangle_budget(asset: UsdAsset) -> list[Issue]:
    root = asset.root()
    if root is None:
        return []
    lod = asset.variant or "lod0"
    budget = asset.options.budgets.get(lod)
    source = "--budget"
    if budget is None:
        match = _LOD_NAME.match(lod)
        budgets = root.GetAttribute("ganhead:lodFaceBudgets").Get()
        if match and budgets is not None and int(match.group(1)) < len(budgets):
            budget = int(budgets[int(match.group(1))])
            source = "ganhead:lodFaceBudgets"
    if budget is None:
        return []
    tris = _triangles(root)
    if tris <= budget:
        return []
    where = str(root.GetPath().AppendVariantSelection(LOD_VARIANT_SET, lod)) if asset.variant else root
    return [
        asset.issue(TRIANGLE_BUDGET, "OverBudget", where, f"{lod} has {tris} triangles, budget {budget} ({source})")
    ]
