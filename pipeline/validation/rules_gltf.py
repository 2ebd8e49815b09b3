"""Minimal glTF 2.0 binary (``.glb``) rules: container, accessors, the 5-joint skin and morph targets.

These complement (not replace) the Khronos glTF validator: they check what our assets promise
(FLAME joints, named morph targets, normalised weights) with no Node.js needed.
"""

from __future__ import annotations

import numpy as np

from pipeline.asset import JOINT_NAMES
from pipeline.asset_names import ARKIT_NAMES, EXPRESSION_NAMES, POSE_NAMES
from pipeline.validation.context import GlbAsset
from pipeline.validation.glb import GlbError
from pipeline.validation.issue import Issue, Severity
from pipeline.validation.rule_spec import AppliesTo, rule
from pipeline.validation.skinning import split_base

GLB_STRUCTURE = "ganhead:GlbStructure"
GLB_ACCESSORS = "ganhead:GlbAccessors"
GLB_SKIN = "ganhead:GlbSkin"
GLB_MORPHS = "ganhead:GlbMorphTargets"
GLB_SPLIT_WEIGHTS = "ganhead:GlbSplitWeightsInRange"
FLOAT = 5126
_NORMALIZED_MAX = {5121: 255.0, 5123: 65535.0}
_KNOWN_NAMES = frozenset(EXPRESSION_NAMES) | frozenset(POSE_NAMES) | frozenset(ARKIT_NAMES)


@rule(
    name=GLB_STRUCTURE,
    doc="The file is a glTF 2.0 binary: 'glTF' magic, version 2, matching length, a JSON chunk "
    "that parses and a BIN chunk large enough for buffer 0.",
    keywords={"gltf", "ci"},
    applies_to=AppliesTo.GLB_FILE,
)
def check_glb_structure(glb: GlbAsset) -> list[Issue]:
    if glb.parse_error is None:
        return []
    error, message = glb.parse_error
    return [glb.issue(GLB_STRUCTURE, error, "", message)]


def _accessor(glb: GlbAsset, index: int) -> tuple[np.ndarray | None, Issue | None]:
    try:
        return glb.glb.read_accessor(index), None
    except GlbError as err:
        return None, glb.issue(GLB_ACCESSORS, err.error, f"/accessors/{index}", err.message)


def _primitives(glb: GlbAsset):
    for mi, mesh in enumerate(glb.glb.list("meshes")):
        for pi, prim in enumerate(mesh.get("primitives", [])):
            yield mi, pi, mesh, prim


@rule(
    name=GLB_ACCESSORS,
    doc="Every accessor lies inside its bufferView and the BIN chunk, float data is finite, vertex "
    "attributes and morph targets share the POSITION count and indices address existing vertices.",
    keywords={"gltf", "ci"},
    applies_to=AppliesTo.GLB_FILE,
)
def check_glb_accessors(glb: GlbAsset) -> list[Issue]:
    if glb.glb is None:
        return []
    issues: list[Issue] = []
    data: dict[int, np.ndarray] = {}
    for i, acc in enumerate(glb.glb.list("accessors")):
        arr, issue = _accessor(glb, i)
        if issue is not None:
            issues.append(issue)
            continue
        data[i] = arr
        if acc.get("componentType") == FLOAT and not np.isfinite(arr).all():
            issues.append(
                glb.issue(
                    GLB_ACCESSORS,
                    "NonFinite",
                    f"/accessors/{i}",
                    f"{int((~np.isfinite(arr)).sum())} NaN/Inf value(s)",
                )
            )
    n_acc = len(glb.glb.list("accessors"))
    for mi, pi, _, prim in _primitives(glb):
        where = f"/meshes/{mi}/primitives/{pi}"
        attributes = dict(prim.get("attributes", {}))
        refs = list(attributes.items())
        if "indices" in prim:
            refs.append(("indices", prim["indices"]))
        for t, target in enumerate(prim.get("targets", [])):
            refs += [(f"targets/{t}/{k}", v) for k, v in target.items()]
        bad_refs = [name for name, ref in refs if not isinstance(ref, int) or not 0 <= ref < n_acc]
        if bad_refs:
            issues.append(glb.issue(GLB_ACCESSORS, "BadReference", where, f"missing accessor(s) for {bad_refs}"))
            continue
        position = attributes.get("POSITION")
        if position not in data:
            continue
        n_vertices = len(data[position])
        mismatched = [name for name, ref in refs if name != "indices" and ref in data and len(data[ref]) != n_vertices]
        if mismatched:
            issues.append(
                glb.issue(
                    GLB_ACCESSORS,
                    "CountMismatch",
                    where,
                    f"{mismatched[:5]} do not have the POSITION count {n_vertices}",
                )
            )
        if "indices" in prim and prim["indices"] in data:
            idx = data[prim["indices"]].astype(np.int64).ravel()
            if idx.size and idx.max() >= n_vertices:
                issues.append(
                    glb.issue(
                        GLB_ACCESSORS,
                        "IndexOutOfRange",
                        where,
                        f"indices reach {int(idx.max())} but there are {n_vertices} vertices",
                    )
                )
    return issues


def _node_name(glb: GlbAsset, index: object) -> str | None:
    nodes = glb.glb.list("nodes")
    if isinstance(index, int) and 0 <= index < len(nodes):
        return str(nodes[index].get("name", ""))
    return None


def _weights(glb: GlbAsset, index: int) -> np.ndarray | None:
    try:
        raw = glb.glb.read_accessor(index)
    except GlbError:
        return None  # ganhead:GlbAccessors reports it
    acc = glb.glb.list("accessors")[index]
    if acc.get("componentType") == FLOAT:
        return raw.astype(np.float64)
    scale = _NORMALIZED_MAX.get(acc.get("componentType"))
    return None if scale is None else raw.astype(np.float64) / scale


@rule(
    name=GLB_SKIN,
    doc="The GLB has a skin with the 5 FLAME joints (root, neck, jaw, left_eye, right_eye); "
    "JOINTS_0 addresses them and WEIGHTS_0 rows are non-negative and sum to 1.",
    keywords={"gltf", "skel", "ci"},
    applies_to=AppliesTo.GLB_FILE,
)
def check_glb_skin(glb: GlbAsset) -> list[Issue]:
    if glb.glb is None:
        return []
    skins = glb.glb.list("skins")
    if not skins:
        return [glb.issue(GLB_SKIN, "MissingSkin", "/skins", "the GLB has no skin")]
    issues: list[Issue] = []
    skin = skins[0]
    joints = skin.get("joints", [])
    if len(joints) != len(JOINT_NAMES):
        issues.append(
            glb.issue(GLB_SKIN, "WrongJointCount", "/skins/0", f"{len(joints)} joints, expected {len(JOINT_NAMES)}")
        )
    else:
        names = [_node_name(glb, j) for j in joints]
        if tuple(names) != JOINT_NAMES:
            issues.append(
                glb.issue(GLB_SKIN, "WrongJointNames", "/skins/0", f"joints are {names}, expected {list(JOINT_NAMES)}")
            )
    n_joints = len(joints)
    for mi, pi, _, prim in _primitives(glb):
        where = f"/meshes/{mi}/primitives/{pi}"
        attrs = prim.get("attributes", {})
        if "JOINTS_0" not in attrs:
            continue
        try:
            ji = glb.glb.read_accessor(attrs["JOINTS_0"]).astype(np.int64)
        except GlbError:
            continue
        if ji.size and ji.max() >= n_joints:
            issues.append(
                glb.issue(
                    GLB_SKIN,
                    "JointIndexOutOfRange",
                    where,
                    f"JOINTS_0 reaches {int(ji.max())} but the skin has {n_joints} joints",
                )
            )
        if "WEIGHTS_0" not in attrs:
            issues.append(glb.issue(GLB_SKIN, "MissingWeights", where, "JOINTS_0 without WEIGHTS_0"))
            continue
        jw = _weights(glb, attrs["WEIGHTS_0"])
        if jw is None:
            continue
        jw = jw[np.isfinite(jw).all(axis=1)]
        if (jw < 0).any():
            issues.append(glb.issue(GLB_SKIN, "NegativeWeight", where, f"{int((jw < 0).sum())} negative weight(s)"))
        ctype = glb.glb.list("accessors")[attrs["WEIGHTS_0"]].get("componentType")
        tol = 1e-4 if ctype == FLOAT else (jw.shape[1] / 2 + 1) / _NORMALIZED_MAX.get(ctype, 255.0)
        sums = jw.sum(axis=1)
        off = np.abs(sums - 1.0) > tol
        if off.any():
            worst = sums[int(np.argmax(np.abs(sums - 1.0)))]
            issues.append(
                glb.issue(
                    GLB_SKIN,
                    "WeightSumNotOne",
                    where,
                    f"{int(off.sum())} vertex weight row(s) do not sum to 1 (worst {worst:.6g})",
                )
            )
    return issues


@rule(
    name=GLB_MORPHS,
    doc="Every mesh with morph targets names them in extras.targetNames, one unique name per target "
    "(exp_XX, pose_XX, their _pos/_neg halves or ARKit-52).",
    keywords={"gltf", "ci"},
    applies_to=AppliesTo.GLB_FILE,
)
def check_glb_morph_targets(glb: GlbAsset) -> list[Issue]:
    if glb.glb is None:
        return []
    issues: list[Issue] = []
    for mi, mesh in enumerate(glb.glb.list("meshes")):
        where = f"/meshes/{mi}"
        counts = {len(p.get("targets", [])) for p in mesh.get("primitives", [])}
        n_targets = max(counts) if counts else 0
        if n_targets == 0:
            continue
        if len(counts) > 1:
            issues.append(
                glb.issue(GLB_MORPHS, "TargetCountMismatch", where, f"primitives have {sorted(counts)} targets")
            )
        extras = mesh.get("extras")
        names = extras.get("targetNames") if isinstance(extras, dict) else None
        if not isinstance(names, list):
            issues.append(glb.issue(GLB_MORPHS, "MissingTargetNames", where, "mesh.extras.targetNames is missing"))
            continue
        if len(names) != n_targets:
            issues.append(
                glb.issue(
                    GLB_MORPHS, "TargetCountMismatch", where, f"{len(names)} targetNames for {n_targets} morph targets"
                )
            )
        weights = mesh.get("weights")
        if weights is not None and len(weights) != n_targets:
            issues.append(
                glb.issue(GLB_MORPHS, "TargetCountMismatch", where, f"{len(weights)} weights for {n_targets} targets")
            )
        duplicates = sorted({str(n) for n in names if names.count(n) > 1})
        if duplicates:
            issues.append(glb.issue(GLB_MORPHS, "DuplicateTargetName", where, f"duplicate names {duplicates[:5]}"))
        unknown = [str(n) for n in names if split_base(str(n))[0] not in _KNOWN_NAMES]
        if unknown:
            issues.append(
                glb.issue(
                    GLB_MORPHS,
                    "UnknownTargetName",
                    where,
                    f"{len(unknown)} name(s) are neither FLAME nor ARKit-52: {unknown[:5]}",
                    Severity.WARNING,
                )
            )
    return issues


@rule(
    name=GLB_SPLIT_WEIGHTS,
    doc="In a split-mode GLB (asset.extras.ganhead.blendshapeWeightMode = split) every animated "
    "morph-target weight lies in [0, 1].",
    keywords={"gltf", "blender", "ci"},
    applies_to=AppliesTo.GLB_FILE,
)
def check_glb_split_weights(glb: GlbAsset) -> list[Issue]:
    if glb.glb is None:
        return []
    extras = (glb.glb.json.get("asset", {}).get("extras") or {}).get("ganhead") or {}
    if not isinstance(extras, dict):
        return []
    if extras.get("blendshapeWeightMode") != "split":
        return []
    issues: list[Issue] = []
    for ai, animation in enumerate(glb.glb.list("animations")):
        samplers = animation.get("samplers", [])
        for ci, channel in enumerate(animation.get("channels", [])):
            if channel.get("target", {}).get("path") != "weights":
                continue
            sampler = channel.get("sampler")
            if not isinstance(sampler, int) or not 0 <= sampler < len(samplers):
                continue
            values = _weights(glb, samplers[sampler].get("output", -1))
            if values is None:
                continue
            values = values[np.isfinite(values)]
            bad = (values < -1e-6) | (values > 1 + 1e-6)
            if bad.any():
                worst = values[bad][np.argmax(np.abs(values[bad] - 0.5))]
                issues.append(
                    glb.issue(
                        GLB_SPLIT_WEIGHTS,
                        "WeightOutOfRange",
                        f"/animations/{ai}/channels/{ci}",
                        f"{int(bad.sum())} morph weight sample(s) outside [0, 1] in split mode (worst {worst:g})",
                    )
                )
    return issues
