"""Animate an exported asset: a new stage that references the asset and adds its SkelAnimation.

The written file holds only the animation: ``/<AssetId>`` references the asset file (by a
relative path), ``/<AssetId>/Skel/Anim`` is the SkelAnimation and the Skeleton's
``skel:animationSource`` points at it. USD composition (and so Blender's USD import, usdview,
Omniverse …) sees the full asset with the animation; keep the two files side by side.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel

from exporters.usd import metadata
from exporters.usd.anim import bind_animation, write_skel_animation
from exporters.usd.blendshape_split import source_of
from exporters.usd.skel import BLENDSHAPE_SCALES_ATTR
from pipeline.animation.sequence import FlameSequence
from pipeline.asset import RigMaps
from pipeline.atomic import atomic_path
from pipeline.errors import UserError


@dataclass(frozen=True)
class AssetRig:
    """What animating an exported asset needs, read back from its file.

    Attributes:
        root_path: the SkelRoot (the asset's defaultPrim).
        skel_path: its Skeleton.
        joints: the Skeleton's joint paths.
        rest_transforms: (J, 4, 4) float64 parent-local rest transforms, column-vector.
        shape_names: the mesh's ``skel:blendShapes``.
        shape_sources: the AvatarAsset shape each one comes from (``exp_03`` for ``exp_03_pos``).
        shape_scales: ``ganhead:blendshapeScales`` (1 where absent).
        weight_mode: ``split`` or ``signed``.
        rig_maps: the ARKit maps authored on the SkelRoot, or None.
        up_axis: the asset stage's up axis token.
    """

    root_path: Sdf.Path
    skel_path: Sdf.Path
    joints: list[str]
    rest_transforms: np.ndarray
    shape_names: list[str]
    shape_sources: list[str]
    shape_scales: list[float]
    weight_mode: str
    rig_maps: RigMaps | None
    up_axis: str


def open_stage(path: Path) -> Usd.Stage:
    """Open a USD file, turning composition/format errors into one UserError line."""
    if not path.is_file():
        raise UserError(f"{path}: asset file not found")
    try:
        stage = Usd.Stage.Open(str(path))
    except Tf.ErrorException as err:
        first = str(err).strip().splitlines()[-1] if str(err).strip() else "unreadable"
        raise UserError(f"{path}: not a readable USD file ({first.strip()})") from None
    if stage is None:
        raise UserError(f"{path}: not a readable USD file")
    return stage


def read_asset_rig(path: Path) -> AssetRig:
    """Read skeleton, blendshape names/scales, weight mode and rig maps of an exported asset.

    Args:
        path: a ``.usd``/``.usda``/``.usdc``/``.usdz`` written by `exporters.usd.export_usd`.

    Returns:
        the rig facts (of the LOD selected by default; all LODs share names and scales).
    """
    stage = open_stage(path)
    root = stage.GetDefaultPrim()
    if not root or not root.IsA(UsdSkel.Root):
        raise UserError(f"{path}: defaultPrim: expected a SkelRoot, got {root.GetPath() if root else 'none'}")
    mesh_prim = None
    for prim in Usd.PrimRange(root):
        if prim.IsA(UsdGeom.Mesh) and prim.HasAPI(UsdSkel.BindingAPI):
            mesh_prim = prim
            break
    if mesh_prim is None:
        raise UserError(f"{path}: {root.GetPath()}: expected a skinned Mesh (SkelBindingAPI) under the SkelRoot")
    binding = UsdSkel.BindingAPI(mesh_prim)
    targets = binding.GetSkeletonRel().GetTargets()
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(targets[0])) if targets else None
    if skel is None or not skel.GetPrim().IsValid():
        raise UserError(f"{mesh_prim.GetPath()}: skel:skeleton: expected a Skeleton target in {path}")
    joints = [str(j) for j in (skel.GetJointsAttr().Get() or [])]
    rest = skel.GetRestTransformsAttr().Get()
    if rest is None or len(rest) != len(joints):
        raise UserError(f"{path}: {skel.GetPath()}.restTransforms: expected {len(joints)} matrices")
    rest_np = np.transpose(np.array([np.array(m) for m in rest], dtype=np.float64), (0, 2, 1))

    mode_attr = root.GetAttribute("ganhead:blendshapeWeightMode")
    mode = str(mode_attr.Get()) if mode_attr and mode_attr.HasAuthoredValue() else "signed"
    names = [str(n) for n in (binding.GetBlendShapesAttr().Get() or [])]
    scales_attr = mesh_prim.GetAttribute(BLENDSHAPE_SCALES_ATTR)
    scales = list(scales_attr.Get()) if scales_attr and scales_attr.HasAuthoredValue() else [1.0] * len(names)
    if len(scales) != len(names):
        raise UserError(
            f"{path}: {mesh_prim.GetPath()}.{BLENDSHAPE_SCALES_ATTR}: expected {len(names)} values, got {len(scales)}"
        )
    if any(abs(s) < 1e-12 for s in scales):
        raise UserError(f"{path}: {mesh_prim.GetPath()}.{BLENDSHAPE_SCALES_ATTR}: expected non-zero scales")
    rig_maps = None
    if root.GetAttribute("ganhead:arkitNames").HasAuthoredValue():
        rig_maps = metadata.read_rig_maps(root, str(path))
    return AssetRig(
        root_path=root.GetPath(),
        skel_path=skel.GetPath(),
        joints=joints,
        rest_transforms=rest_np,
        shape_names=names,
        shape_sources=[source_of(n, mode) for n in names],
        shape_scales=[float(s) for s in scales],
        weight_mode=mode,
        rig_maps=rig_maps,
        up_axis=str(UsdGeom.GetStageUpAxis(stage)),
    )


def write_animation_file(asset_path: Path, out_path: Path, sequence: FlameSequence, where: str) -> Path:
    """Write ``out_path``: a stage referencing ``asset_path`` plus the SkelAnimation of ``sequence``.

    Args:
        asset_path: the exported asset.
        out_path: ``.usd``/``.usda``/``.usdc`` to write (atomically).
        sequence: θ, ψ and fps (split-mode weights must fit the asset's scales).
        where: the sequence's name for error messages.

    Returns:
        ``out_path``.
    """
    asset_path, out_path = Path(asset_path), Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in (".usd", ".usda", ".usdc"):
        raise UserError(f"{out_path}: --out: expected a .usd, .usda or .usdc file, got {out_path.suffix!r}")
    if asset_path.resolve() == out_path.resolve():
        raise UserError(f"{out_path}: --out must differ from the asset file")
    rig = read_asset_rig(asset_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    rel = os.path.relpath(asset_path.resolve(), out_path.parent.resolve())
    ref = rel if rel.startswith("..") else f"./{rel}"

    # Author in a file next to the output so the relative reference resolves while authoring.
    with atomic_path(out_path, suffix=out_path.suffix) as tmp:  # USD picks the file format from the suffix
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageUpAxis(stage, rig.up_axis)
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
        root = stage.DefinePrim(rig.root_path, "SkelRoot")
        root.GetReferences().AddReference(ref.replace(os.sep, "/"))
        stage.SetDefaultPrim(root)
        skel_prim = stage.GetPrimAtPath(rig.skel_path)
        if not skel_prim:
            raise UserError(f"{asset_path}: {rig.skel_path}: the Skeleton is not reachable through the reference")
        anim_path = rig.skel_path.AppendChild("Anim")
        write_skel_animation(
            stage,
            anim_path,
            rig.joints,
            rig.rest_transforms,
            sequence,
            rig.shape_names,
            rig.shape_sources,
            rig.shape_scales,
            rig.weight_mode,
            where=where,
        )
        bind_animation(skel_prim, anim_path)
        if not stage.GetRootLayer().Save():
            raise OSError(f"{out_path}: saving the animation layer failed")
        del stage
    return out_path
