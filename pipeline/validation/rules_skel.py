"""UsdSkel rules: the FLAME skeleton, skin influences, blendshapes, split-mode weights and the
deformation at probe poses.

Rules that interpret data another rule checks structurally (weights need consistent influence
arrays, probe poses need sound influences and blendshapes) stay silent when that structure is
broken, so one defect is reported by the rule that owns it.
"""

from __future__ import annotations

import math

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel

from pipeline.asset import JOINT_NAMES, JOINT_PARENTS
from pipeline.asset_names import ARKIT_NAMES, EXPRESSION_NAMES, POSE_NAMES
from pipeline.validation.context import Diagnostic, UsdAsset, capture_diagnostics
from pipeline.validation.issue import Issue, Severity
from pipeline.validation.rule_spec import AppliesTo, rule
from pipeline.validation.skinning import (
    SkinTarget,
    blendshape_targets,
    deform,
    influence_arrays,
    joint_count,
    pose_features,
    rotation,
    shape_weights,
    skin_targets,
    skinning_transforms,
    split_base,
    structure_sound,
)

SKELETON_JOINTS = "ganhead:SkeletonJoints"
JOINT_INFLUENCES = "ganhead:JointInfluencesConsistent"
JOINT_INDICES = "ganhead:JointIndicesInRange"
JOINT_WEIGHTS = "ganhead:JointWeightsNormalized"
BLENDSHAPE_TARGETS = "ganhead:BlendShapeTargetsMatch"
BLENDSHAPE_OFFSETS = "ganhead:BlendShapeOffsetsValid"
BLENDSHAPE_NAMES = "ganhead:BlendShapeNames"
SPLIT_WEIGHTS = "ganhead:SplitWeightsInRange"
PROBE_POSES = "ganhead:ProbePoses"


def _joint_paths() -> tuple[str, ...]:
    paths: list[str] = []
    for name, parent in zip(JOINT_NAMES, JOINT_PARENTS, strict=True):
        paths.append(name if parent < 0 else f"{paths[parent]}/{name}")
    return tuple(paths)


EXPECTED_JOINTS: tuple[str, ...] = _joint_paths()  # root, root/neck, root/neck/jaw, root/neck/left_eye, ...
WEIGHT_SUM_TOLERANCE = 1e-4
SPLIT_WEIGHT_TOLERANCE = 1e-6
WEIGHT_MODE_ATTR = "ganhead:blendshapeWeightMode"
SCALES_ATTR = "ganhead:blendshapeScales"
WEIGHT_MODES = ("split", "signed")
BOUND_FACTOR = 2.0
PSI_PROBE = 2.0
# name → joint-local rotations (joint name → (axis, radians)) and the expression coefficient ψ.
PROBES: tuple[tuple[str, dict[str, tuple[str, float]], float], ...] = (
    ("rest", {}, 0.0),
    ("jaw open 0.3 rad", {"jaw": ("x", 0.3)}, 0.0),
    ("neck +30 deg", {"neck": ("y", math.radians(30))}, 0.0),
    ("neck -30 deg", {"neck": ("y", -math.radians(30))}, 0.0),
    ("neck nod +30 deg", {"neck": ("x", math.radians(30))}, 0.0),
    ("eyes yaw 0.4 rad", {"left_eye": ("y", 0.4), "right_eye": ("y", 0.4)}, 0.0),
    ("eyes pitch -0.3 rad", {"left_eye": ("x", -0.3), "right_eye": ("x", -0.3)}, 0.0),
    ("psi +2", {}, PSI_PROBE),
    ("psi -2", {}, -PSI_PROBE),
    ("jaw open 0.3 rad, psi +2", {"jaw": ("x", 0.3)}, PSI_PROBE),
)


@rule(
    name=SKELETON_JOINTS,
    doc="The Skeleton has the 5 FLAME joints root, root/neck, root/neck/jaw, root/neck/left_eye, "
    "root/neck/right_eye, with one bind and one rest transform each.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Skeleton",),
)
def check_skeleton_joints(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    skel = UsdSkel.Skeleton(prim)
    joints = [str(j) for j in (skel.GetJointsAttr().Get() or [])]
    issues: list[Issue] = []
    if len(joints) != len(EXPECTED_JOINTS):
        issues.append(
            asset.issue(
                SKELETON_JOINTS, "WrongJointCount", prim, f"{len(joints)} joints, expected {len(EXPECTED_JOINTS)}"
            )
        )
    elif tuple(joints) != EXPECTED_JOINTS:
        issues.append(
            asset.issue(
                SKELETON_JOINTS, "WrongJointNames", prim, f"joints are {joints}, expected {list(EXPECTED_JOINTS)}"
            )
        )
    for attr in (skel.GetBindTransformsAttr(), skel.GetRestTransformsAttr()):
        value = attr.Get()
        if value is None:
            issues.append(asset.issue(SKELETON_JOINTS, "MissingTransforms", prim, f"{attr.GetName()} is not authored"))
        elif len(value) != len(joints):
            issues.append(
                asset.issue(
                    SKELETON_JOINTS,
                    "TransformCountMismatch",
                    prim,
                    f"{attr.GetName()} has {len(value)} entries for {len(joints)} joints",
                )
            )
    return issues


def _is_skinned(prim: Usd.Prim) -> bool:
    api = UsdSkel.BindingAPI(prim)
    return (
        prim.HasAPI(UsdSkel.BindingAPI)
        or api.GetJointIndicesPrimvar().HasAuthoredValue()
        or api.GetJointWeightsPrimvar().HasAuthoredValue()
    )


@rule(
    name=JOINT_INFLUENCES,
    doc="A skinned mesh is bound to a Skeleton and has jointIndices and jointWeights with the same "
    "elementSize and interpolation (vertex or constant) and sizes that match its points.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_joint_influences(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    if not _is_skinned(prim):
        return []
    api = UsdSkel.BindingAPI(prim)
    issues: list[Issue] = []
    if not api.GetInheritedSkeleton():
        issues.append(
            asset.issue(JOINT_INFLUENCES, "MissingSkeleton", prim, "skel:skeleton does not resolve to a Skeleton")
        )
    ji, jw = api.GetJointIndicesPrimvar(), api.GetJointWeightsPrimvar()
    missing = [pv.GetName() for pv in (ji, jw) if not pv.HasAuthoredValue()]
    if missing:
        return issues + [asset.issue(JOINT_INFLUENCES, "MissingInfluences", prim, f"{', '.join(missing)} not authored")]
    if ji.GetElementSize() != jw.GetElementSize():
        issues.append(
            asset.issue(
                JOINT_INFLUENCES,
                "ElementSizeMismatch",
                prim,
                f"jointIndices elementSize {ji.GetElementSize()} != jointWeights elementSize {jw.GetElementSize()}",
            )
        )
        return issues
    interp_i, interp_w = ji.GetInterpolation(), jw.GetInterpolation()
    if interp_i != interp_w or interp_i not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.constant):
        issues.append(
            asset.issue(
                JOINT_INFLUENCES,
                "BadInterpolation",
                prim,
                f"interpolations are {interp_i}/{interp_w}, expected both vertex (or both constant)",
            )
        )
        return issues
    k = ji.GetElementSize()
    points = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    rows = (0 if points is None else len(points)) if interp_i == UsdGeom.Tokens.vertex else 1
    n_i, n_w = len(ji.Get()), len(jw.Get())
    if n_i != rows * k or n_w != rows * k:
        issues.append(
            asset.issue(
                JOINT_INFLUENCES,
                "SizeMismatch",
                prim,
                f"jointIndices has {n_i} and jointWeights {n_w} values, expected {rows} x elementSize {k} = {rows * k}",
            )
        )
    return issues


@rule(
    name=JOINT_INDICES,
    doc="Every joint index is >= 0 and < the number of joints it addresses.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_joint_indices_in_range(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    arrays = influence_arrays(prim)
    n_joints = joint_count(prim)
    if arrays is None or n_joints is None:
        return []
    ji = arrays[0]
    bad = (ji < 0) | (ji >= n_joints)
    if not bad.any():
        return []
    row = int(np.nonzero(bad.any(axis=1))[0][0])
    return [
        asset.issue(
            JOINT_INDICES,
            "IndexOutOfRange",
            prim,
            f"{int(bad.sum())} joint index(es) outside 0..{n_joints - 1}, first at point {row}: {ji[row].tolist()}",
        )
    ]


@rule(
    name=JOINT_WEIGHTS,
    doc="Joint weights are non-negative, each point's weights sum to 1, and they are sorted by weight.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_joint_weights_normalized(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    arrays = influence_arrays(prim)
    if arrays is None:
        return []
    jw = arrays[1]
    finite = np.isfinite(jw).all(axis=1)
    jw = jw[finite]
    issues: list[Issue] = []
    if (jw < 0).any():
        issues.append(
            asset.issue(
                JOINT_WEIGHTS, "NegativeWeight", prim, f"{int((jw < 0).sum())} negative weight(s), min {jw.min():g}"
            )
        )
    sums = jw.sum(axis=1)
    off = np.abs(sums - 1.0) > WEIGHT_SUM_TOLERANCE
    if off.any():
        row = int(np.argmax(np.abs(sums - 1.0)))
        issues.append(
            asset.issue(
                JOINT_WEIGHTS,
                "WeightSumNotOne",
                prim,
                f"{int(off.sum())} point(s) whose weights do not sum to 1 (worst sum {sums[row]:.6g})",
            )
        )
    if jw.shape[1] > 1 and (np.diff(jw, axis=1) > 1e-7).any():
        issues.append(
            asset.issue(
                JOINT_WEIGHTS,
                "NotSorted",
                prim,
                f"{int((np.diff(jw, axis=1) > 1e-7).any(axis=1).sum())} point(s) with influences not sorted by "
                "descending weight (engines that keep fewer influences drop the wrong ones)",
                Severity.WARNING,
            )
        )
    return issues


@rule(
    name=BLENDSHAPE_TARGETS,
    doc="The mesh's skel:blendShapes and skel:blendShapeTargets pair up one to one with the target prims named "
    "as the tokens, and ganhead:blendshapeScales has one usable scale per shape.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_blendshape_targets(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    api = UsdSkel.BindingAPI(prim)
    if not (api.GetBlendShapesAttr().HasAuthoredValue() or api.GetBlendShapeTargetsRel().HasAuthoredTargets()):
        return []
    names, targets = blendshape_targets(prim)
    issues: list[Issue] = []
    if len(names) != len(targets):
        extra = names[len(targets) :] if len(names) > len(targets) else []
        detail = f" (no target for {extra[:5]})" if extra else ""
        issues.append(
            asset.issue(
                BLENDSHAPE_TARGETS,
                "CountMismatch",
                prim,
                f"{len(names)} skel:blendShapes tokens but {len(targets)} skel:blendShapeTargets{detail}",
            )
        )
    rel_paths = list(api.GetBlendShapeTargetsRel().GetForwardedTargets())
    for path, target in zip(rel_paths, targets, strict=True):
        if target is None:
            issues.append(
                asset.issue(BLENDSHAPE_TARGETS, "BadTarget", str(path), "blendshape target is not a BlendShape prim")
            )
    for i, (name, target) in enumerate(zip(names, targets, strict=False)):
        if target is not None and target.GetName() != name:
            issues.append(
                asset.issue(
                    BLENDSHAPE_TARGETS,
                    "NameMismatch",
                    prim,
                    f"skel:blendShapes[{i}] is {name!r} but its target prim is {target.GetName()!r}",
                )
            )
            break
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        issues.append(asset.issue(BLENDSHAPE_TARGETS, "DuplicateName", prim, f"duplicate shape names {duplicates[:5]}"))
    if issues:
        return issues
    scales_attr = prim.GetAttribute(SCALES_ATTR)
    scales = scales_attr.Get() if scales_attr else None
    if scales is None:
        return [asset.issue(BLENDSHAPE_TARGETS, "MissingScales", prim, f"{SCALES_ATTR} is not authored")]
    if len(scales) != len(names):
        return [
            asset.issue(
                BLENDSHAPE_TARGETS,
                "ScalesCountMismatch",
                prim,
                f"{SCALES_ATTR} has {len(scales)} entries for {len(names)} shapes",
            )
        ]
    bad = []
    for name, scale in zip(names, scales, strict=True):
        if not math.isfinite(scale):
            continue
        if scale == 0 or (name.endswith("_pos") and scale < 0) or (name.endswith("_neg") and scale > 0):
            bad.append(f"{name}={scale:g}")
    if bad:
        issues.append(
            asset.issue(
                BLENDSHAPE_TARGETS,
                "BadScale",
                prim,
                f"scales must be non-zero, > 0 for _pos and < 0 for _neg shapes: {bad[:5]}",
            )
        )
    return issues


@rule(
    name=BLENDSHAPE_OFFSETS,
    doc="Each BlendShape's offsets match its pointIndices (or the point count when dense) and every "
    "point index addresses a point of the mesh.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_blendshape_offsets(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    points = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    n_points = 0 if points is None else len(points)
    _, targets = blendshape_targets(prim)
    issues: list[Issue] = []
    for target in targets:
        if target is None:
            continue
        shape = UsdSkel.BlendShape(target)
        offsets = shape.GetOffsetsAttr().Get()
        n_off = 0 if offsets is None else len(offsets)
        indices = shape.GetPointIndicesAttr().Get()
        normal_offsets = shape.GetNormalOffsetsAttr().Get()
        if indices is None or len(indices) == 0:
            if n_off != n_points:
                issues.append(
                    asset.issue(
                        BLENDSHAPE_OFFSETS,
                        "SizeMismatch",
                        target,
                        f"{n_off} offsets without pointIndices, expected one per point ({n_points})",
                    )
                )
            continue
        idx = np.asarray(indices, dtype=np.int64)
        if len(idx) != n_off:
            issues.append(
                asset.issue(BLENDSHAPE_OFFSETS, "SizeMismatch", target, f"{n_off} offsets but {len(idx)} pointIndices")
            )
        if normal_offsets is not None and len(normal_offsets) not in (0, n_off):
            issues.append(
                asset.issue(
                    BLENDSHAPE_OFFSETS,
                    "SizeMismatch",
                    target,
                    f"{len(normal_offsets)} normalOffsets but {n_off} offsets",
                )
            )
        if idx.min() < 0 or idx.max() >= n_points:
            issues.append(
                asset.issue(
                    BLENDSHAPE_OFFSETS,
                    "IndexOutOfRange",
                    target,
                    f"pointIndices reach {int(idx.max())} (min {int(idx.min())}); the mesh has {n_points} points",
                )
            )
    return issues


def weight_mode(asset: UsdAsset) -> str | None:
    """The root's ``ganhead:blendshapeWeightMode`` value, or None when it is not authored."""
    root = asset.root()
    attr = root.GetAttribute(WEIGHT_MODE_ATTR) if root is not None else None
    if attr is None or not attr.HasAuthoredValue():
        return None
    return str(attr.Get())


_FLAME_NAMES = frozenset(EXPRESSION_NAMES) | frozenset(POSE_NAMES)
_ARKIT = frozenset(ARKIT_NAMES)


@rule(
    name=BLENDSHAPE_NAMES,
    doc="Blendshapes are named exp_00..exp_49, pose_00..pose_35 and the ARKit-52 names; in split "
    "mode the FLAME sets carry _pos/_neg halves and ARKit shapes stay single.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_blendshape_names(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    names, _ = blendshape_targets(prim)
    mode = weight_mode(asset)
    unknown, unsplit, split_in_signed = [], [], []
    for name in names:
        base, split = split_base(name)
        if split and base in _FLAME_NAMES:
            if mode == "signed":
                split_in_signed.append(name)
        elif name in _FLAME_NAMES:
            if mode == "split":
                unsplit.append(name)
        elif name not in _ARKIT:
            unknown.append(name)
    issues: list[Issue] = []
    if unsplit:
        issues.append(
            asset.issue(
                BLENDSHAPE_NAMES,
                "UnsplitShape",
                prim,
                f"split mode but {len(unsplit)} signed FLAME shape(s) are not split into _pos/_neg: {unsplit[:5]}",
            )
        )
    if split_in_signed:
        issues.append(
            asset.issue(
                BLENDSHAPE_NAMES,
                "SplitShapeInSignedMode",
                prim,
                f"signed mode but {len(split_in_signed)} shape(s) are split halves: {split_in_signed[:5]}",
            )
        )
    if unknown:
        issues.append(
            asset.issue(
                BLENDSHAPE_NAMES,
                "UnknownName",
                prim,
                f"{len(unknown)} shape name(s) are neither FLAME (exp_XX, pose_XX) nor ARKit-52: {unknown[:5]}",
                Severity.WARNING,
            )
        )
    return issues


@rule(
    name=SPLIT_WEIGHTS,
    doc="The root declares ganhead:blendshapeWeightMode (split or signed); in split mode every "
    "animated blendshape weight lies in [0, 1], the range Blender, FBX and engines keep.",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_split_weights_in_range(asset: UsdAsset) -> list[Issue]:
    root = asset.root()
    if root is None:
        return []
    mode = weight_mode(asset)
    if mode is None:
        return [asset.issue(SPLIT_WEIGHTS, "MissingWeightMode", root, f"{WEIGHT_MODE_ATTR} is not authored")]
    if mode not in WEIGHT_MODES:
        return [
            asset.issue(
                SPLIT_WEIGHTS, "BadWeightMode", root, f"{WEIGHT_MODE_ATTR} is {mode!r}, expected split or signed"
            )
        ]
    if mode != "split":
        return []
    issues: list[Issue] = []
    for prim in Usd.PrimRange(root, Usd.TraverseInstanceProxies()):
        if not prim.IsA(UsdSkel.Animation):
            continue
        attr = UsdSkel.Animation(prim).GetBlendShapeWeightsAttr()
        times = [Usd.TimeCode.Default()] + [Usd.TimeCode(t) for t in attr.GetTimeSamples()]
        n_bad, worst, first = 0, 0.0, None
        for t in times:
            value = attr.Get(t)
            if value is None or len(value) == 0:
                continue
            w = np.asarray(value, dtype=np.float64)
            w = w[np.isfinite(w)]
            bad = (w < -SPLIT_WEIGHT_TOLERANCE) | (w > 1 + SPLIT_WEIGHT_TOLERANCE)
            if bad.any():
                n_bad += int(bad.sum())
                extreme = w[bad][np.argmax(np.abs(w[bad] - 0.5))]
                worst = extreme if abs(extreme - 0.5) > abs(worst - 0.5) else worst
                first = first or ("default" if t.IsDefault() else f"{t.GetValue():g}")
        if n_bad:
            issues.append(
                asset.issue(
                    SPLIT_WEIGHTS,
                    "WeightOutOfRange",
                    prim,
                    f"{n_bad} blendShapeWeights sample value(s) outside [0, 1] in split mode "
                    f"(worst {worst:g}, first at time {first})",
                )
            )
    return issues


def _probe_ready(target: SkinTarget) -> np.ndarray | None:
    """Rest points when the mesh's inputs are sound enough to deform meaningfully, else None."""
    points = UsdGeom.Mesh(target.prim).GetPointsAttr().Get()
    if points is None or len(points) == 0:
        return None
    rest = np.asarray(points, dtype=np.float64)
    if not np.isfinite(rest).all() or not structure_sound(target.prim):
        return None
    arrays = influence_arrays(target.prim)
    if arrays is None or not np.isfinite(arrays[1]).all():
        return None
    return rest


@rule(
    name=PROBE_POSES,
    doc="UsdSkel reaches every skinned mesh, and its points skinned at probe poses (jaw 0.3 rad, "
    "neck +-30 deg, eye rotations, psi = +-2) are finite and stay within 2x the rest extent of all "
    "its skinned meshes (an avatar's parts together).",
    keywords={"usd", "skel", "blender", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_probe_poses(asset: UsdAsset) -> list[Issue]:
    diags: list[Diagnostic] = []  # Tf diagnostics are ganhead:NoTfDiagnostics' to report
    issues: list[Issue] = []
    with capture_diagnostics(diags):
        targets, unreached = skin_targets(asset.stage)
        for prim in unreached:
            issues.append(
                asset.issue(
                    PROBE_POSES,
                    "NotSkinnable",
                    prim,
                    "UsdSkel does not reach this skinned mesh (every ancestor below the SkelRoot must be Imageable)",
                )
            )
        extent = _rest_extent(targets)
        for target in targets:
            issues += _probe_target(asset, target, extent)
    return issues


def _rest_bind(target: SkinTarget, rest: np.ndarray) -> np.ndarray:
    geom_bind = np.asarray(target.skinning_query.GetGeomBindTransform(), dtype=np.float64)
    return (np.c_[rest, np.ones(len(rest))] @ geom_bind)[:, :3]


def _rest_extent(targets: list[SkinTarget]) -> tuple[np.ndarray, float] | None:
    """Centre and half-diagonal of every skinned mesh's rest points together (an avatar's parts share one bound)."""
    boxes = []
    for target in targets:
        rest = _probe_ready(target)
        if rest is not None:
            bound = _rest_bind(target, rest)
            boxes += [bound.min(axis=0), bound.max(axis=0)]
    if not boxes:
        return None
    lo, hi = np.min(boxes, axis=0), np.max(boxes, axis=0)
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)


def _probe_target(asset: UsdAsset, target: SkinTarget, extent: tuple[np.ndarray, float] | None) -> list[Issue]:
    rest = _probe_ready(target)
    if rest is None or extent is None:
        return []
    joint_names = [str(j).rsplit("/", 1)[-1] for j in target.skel_query.GetJointOrder()]
    centre, radius = extent
    names, _ = blendshape_targets(target.prim)
    scales_value = target.prim.GetAttribute(SCALES_ATTR).Get() if target.prim.GetAttribute(SCALES_ATTR) else None
    scales = list(scales_value) if scales_value is not None and len(scales_value) == len(names) else [1.0] * len(names)
    issues: list[Issue] = []
    for probe, joint_rotations, psi in PROBES:
        if any(j not in joint_names for j in joint_rotations):
            continue
        rotations = {name: rotation(axis, angle) for name, (axis, angle) in joint_rotations.items()}
        xforms = skinning_transforms(target.skel_query, {joint_names.index(n): r for n, r in rotations.items()})
        if xforms is None:
            return []
        coefficients = pose_features(rotations)
        coefficients.update({name: psi for name in EXPRESSION_NAMES})
        weights = shape_weights(names, scales, coefficients) if names else None
        skinned = deform(target, rest, xforms, weights, Usd.TimeCode.Default())
        if skinned is None:
            issues.append(
                asset.issue(PROBE_POSES, "SkinningFailed", target.prim, f"UsdSkel could not skin the mesh at '{probe}'")
            )
            break
        if not np.isfinite(skinned).all():
            issues.append(
                asset.issue(
                    PROBE_POSES,
                    "NonFiniteSkinnedPoints",
                    target.prim,
                    f"{int((~np.isfinite(skinned)).any(axis=1).sum())} skinned point(s) are NaN/Inf at '{probe}'",
                )
            )
            continue
        reach = float(np.linalg.norm(skinned - centre, axis=1).max())
        if radius > 0 and reach > BOUND_FACTOR * radius:
            issues.append(
                asset.issue(
                    PROBE_POSES,
                    "UnboundedSkinnedPoints",
                    target.prim,
                    f"at '{probe}' a skinned point lies {reach:.4g} from the rest centre, more than "
                    f"{BOUND_FACTOR:g}x the rest half-diagonal ({radius:.4g})",
                )
            )
    return issues
