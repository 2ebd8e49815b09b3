"""Part rules: an avatar's meshes are its parts (skin, eyeballs, hair, clothing), named and skinned as such.

Every Mesh under ``/<id>/Geom`` written by the exporter carries ``ganhead:part``; these rules
read it. Files without the attribute (single-mesh assets) have nothing to check here.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel

from pipeline.asset import AVATAR_PARTS, part_prim_name
from pipeline.validation.context import UsdAsset
from pipeline.validation.issue import Issue
from pipeline.validation.rule_spec import AppliesTo, rule

AVATAR_PARTS_RULE = "ganhead:AvatarParts"
PART_ATTR = "ganhead:part"
EYE_JOINTS = {"left_eye": 3, "right_eye": 4}
RIGID_TOLERANCE = 1e-4


@rule(
    name=AVATAR_PARTS_RULE,
    doc="Each part mesh names a known part (skin, left_eye, right_eye, hair, clothing) in ganhead:part, "
    "is called after it (Head, LeftEye, RightEye, Hair, Clothing), has points and faces, appears once "
    "per SkelRoot, and an eyeball follows only its eye joint (weight 1), so gaze turns the iris.",
    keywords={"usd", "skel", "parts", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("SkelRoot",),
)
def check_avatar_parts(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    issues: list[Issue] = []
    seen: dict[str, Usd.Prim] = {}
    for mesh_prim in Usd.PrimRange(prim):
        attr = mesh_prim.GetAttribute(PART_ATTR)
        if not mesh_prim.IsA(UsdGeom.Mesh) or not attr or not attr.HasAuthoredValue():
            continue
        part = str(attr.Get())
        if part not in AVATAR_PARTS:
            issues.append(
                asset.issue(
                    AVATAR_PARTS_RULE, "UnknownPart", mesh_prim, f"part {part!r}, expected one of {AVATAR_PARTS}"
                )
            )
            continue
        if mesh_prim.GetName() != part_prim_name(part):
            issues.append(
                asset.issue(
                    AVATAR_PARTS_RULE,
                    "PartNameMismatch",
                    mesh_prim,
                    f"the {part} mesh is called {mesh_prim.GetName()!r}, expected {part_prim_name(part)!r}",
                )
            )
        if part in seen:
            issues.append(
                asset.issue(AVATAR_PARTS_RULE, "DuplicatePart", mesh_prim, f"{part} also at {seen[part].GetPath()}")
            )
        seen[part] = mesh_prim
        mesh = UsdGeom.Mesh(mesh_prim)
        points, counts = mesh.GetPointsAttr().Get(), mesh.GetFaceVertexCountsAttr().Get()
        if not points or not counts:
            issues.append(asset.issue(AVATAR_PARTS_RULE, "EmptyPart", mesh_prim, f"the {part} mesh has no faces"))
            continue
        if part in EYE_JOINTS:
            issues.extend(_rigid_eye(asset, mesh_prim, part))
    if seen and "skin" not in seen:
        issues.append(asset.issue(AVATAR_PARTS_RULE, "MissingSkin", prim, f"parts {sorted(seen)} but no skin mesh"))
    return issues


def _rigid_eye(asset: UsdAsset, prim: Usd.Prim, part: str) -> list[Issue]:
    api = UsdSkel.BindingAPI(prim)
    ji, jw = api.GetJointIndicesPrimvar(), api.GetJointWeightsPrimvar()
    if not ji.HasAuthoredValue() or not jw.HasAuthoredValue():
        return [asset.issue(AVATAR_PARTS_RULE, "EyeNotSkinned", prim, f"the {part} mesh has no joint influences")]
    k = max(ji.GetElementSize(), 1)
    indices = np.asarray(ji.Get(), np.int64)
    weights = np.asarray(jw.Get(), np.float64)
    if indices.size != weights.size or indices.size % k:
        return []  # influence structure is ganhead:JointInfluencesConsistent's to report
    indices, weights = indices.reshape(-1, k), weights.reshape(-1, k)
    joint = EYE_JOINTS[part]
    on_eye = np.where(indices == joint, weights, 0.0).sum(axis=1)
    worst = float(np.abs(on_eye - 1.0).max()) if len(on_eye) else 0.0
    if worst > RIGID_TOLERANCE:
        bad = int((np.abs(on_eye - 1.0) > RIGID_TOLERANCE).sum())
        return [
            asset.issue(
                AVATAR_PARTS_RULE,
                "EyeNotRigid",
                prim,
                f"{bad} of {len(on_eye)} points weigh {1.0 - worst:.4f} or less on joint {joint} ({part}); "
                "an eyeball must follow its eye joint alone",
            )
        ]
    return []
