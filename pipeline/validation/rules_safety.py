"""Rules against hostile or incomplete assets: references that leave the asset, an avatar missing
its skeleton, skinned mesh or material in some LOD, a GLB skin with no mesh, NaN hidden in a variant
that is not selected."""

from __future__ import annotations

import math

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdShade, UsdSkel

from pipeline.validation.context import GlbAsset, UsdAsset
from pipeline.validation.issue import Issue
from pipeline.validation.rule_spec import AppliesTo, rule

REFERENCED_FILES = "ganhead:ReferencedFiles"
AVATAR_COMPLETE = "ganhead:AvatarComplete"
GLB_SKINNED_MESH = "ganhead:GlbSkinnedMesh"
FINITE_ALL_VARIANTS = "ganhead:FiniteInAllVariants"
LOD_SET = "LOD"


@rule(
    name=REFERENCED_FILES,
    doc="Every sublayer, reference, payload and asset-valued attribute names a regular file inside the "
    "asset's folder (or a search path): no absolute paths, '..', links out of it, FIFOs or devices.",
    keywords={"usd", "files", "ci"},
    applies_to=AppliesTo.USD_FILE,
)
def check_referenced_files(asset: UsdAsset) -> list[Issue]:
    return [
        asset.issue(
            REFERENCED_FILES,
            p.error,
            p.where if p.where.startswith("/") else None,
            f"{p.kind} path in {p.layer.rsplit('/', 1)[-1]}: {p.message}",
        )  # fmt: skip
        for p in asset.references
    ]


def _skinned(mesh: Usd.Prim) -> bool:
    binding = UsdSkel.BindingAPI(mesh)
    joints = binding.GetJointIndicesPrimvar()
    return bool(joints and joints.IsDefined() and joints.HasAuthoredValue())


@rule(
    name=AVATAR_COMPLETE,
    doc="In every LOD variant the avatar's SkelRoot holds a Skeleton, at least one skinned Mesh, and "
    "every skinned Mesh is bound to a Material.",
    keywords={"usd", "skel", "shade", "ci"},
    applies_to=AppliesTo.USD_STAGE,
)
def check_avatar_complete(asset: UsdAsset) -> list[Issue]:
    root = asset.root()
    if root is None or not root.IsA(UsdSkel.Root):
        return []  # ganhead:SkelRoot reports it
    where = f" (LOD {asset.variant})" if asset.variant else ""
    prims = list(Usd.PrimRange(root, Usd.TraverseInstanceProxies()))
    issues: list[Issue] = []
    if not any(p.IsA(UsdSkel.Skeleton) for p in prims):
        issues.append(asset.issue(AVATAR_COMPLETE, "NoSkeleton", root, f"no Skeleton under the SkelRoot{where}"))
    skinned = [p for p in prims if p.IsA(UsdGeom.Mesh) and _skinned(p)]
    if not skinned:
        issues.append(asset.issue(AVATAR_COMPLETE, "NoSkinnedMesh", root, f"no skinned Mesh under the SkelRoot{where}"))
    for mesh in skinned:
        material, _ = UsdShade.MaterialBindingAPI(mesh).ComputeBoundMaterial()
        if not material:
            issues.append(
                asset.issue(AVATAR_COMPLETE, "NoMaterial", mesh, f"skinned Mesh has no bound Material{where}")
            )
    return issues


@rule(
    name=GLB_SKINNED_MESH,
    doc="A GLB with a skin has a node that carries both a mesh and that skin.",
    keywords={"gltf", "ci"},
    applies_to=AppliesTo.GLB_FILE,
)
def check_glb_skinned_mesh(glb: GlbAsset) -> list[Issue]:
    if glb.glb is None or not glb.glb.list("skins"):
        return []
    nodes = glb.glb.list("nodes")
    if not glb.glb.list("meshes"):
        return [glb.issue(GLB_SKINNED_MESH, "NoMesh", "/meshes", "the file has a skin but no mesh")]
    if not any("mesh" in n and "skin" in n for n in nodes):
        return [glb.issue(GLB_SKINNED_MESH, "NoSkinnedNode", "/nodes", "no node carries both a mesh and a skin")]
    return []


def _non_finite(value: object) -> int:
    if isinstance(value, float):
        return 0 if math.isfinite(value) else 1
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return 0
    if arr.dtype.kind not in "fc":
        return 0
    return int(arr.size - np.count_nonzero(np.isfinite(arr)))


def _selected(stage: Usd.Stage, prim_path: Sdf.Path, vset: str) -> str | None:
    prim = stage.GetPrimAtPath(prim_path.StripAllVariantSelections())
    if not prim:
        return None
    return prim.GetVariantSets().GetVariantSelection(vset) or None


@rule(
    name=FINITE_ALL_VARIANTS,
    doc="No NaN or Inf in variants that are not selected (other than LOD, whose variants are all "
    "checked composed): read from the layers themselves.",
    keywords={"usd", "ci"},
    applies_to=AppliesTo.USD_FILE,
)
def check_finite_in_all_variants(asset: UsdAsset) -> list[Issue]:
    if asset.stage is None:
        return []
    issues: list[Issue] = []
    for layer in asset.stage.GetUsedLayers():
        if layer.anonymous:
            continue
        found: list[Sdf.Path] = []

        def visit(path: Sdf.Path, layer: Sdf.Layer = layer, found: list[Sdf.Path] = found) -> None:
            if not path.IsPropertyPath() or not path.ContainsPrimVariantSelection():
                return
            spec = layer.GetAttributeAtPath(path)
            if spec is None:
                return
            bad = _non_finite(spec.default) if spec.HasDefaultValue() else 0
            for t in layer.ListTimeSamplesForPath(path):
                bad += _non_finite(layer.QueryTimeSample(path, t))
            if bad:
                found.append(path)

        layer.Traverse(Sdf.Path.absoluteRootPath, visit)
        for path in found:
            hidden = []
            prefix = path.GetPrimPath()
            while prefix and prefix != Sdf.Path.absoluteRootPath:
                if prefix.IsPrimVariantSelectionPath():
                    vset, name = prefix.GetVariantSelection()
                    if vset != LOD_SET and _selected(asset.stage, prefix.GetParentPath(), vset) != name:
                        hidden.append(f"{vset}={name}")
                prefix = prefix.GetParentPath()
            if hidden:
                issues.append(asset.issue(FINITE_ALL_VARIANTS, "NonFiniteValue", str(path),
                                          f"NaN/Inf in the unselected variant {', '.join(hidden)}"))  # fmt: skip
    return issues
