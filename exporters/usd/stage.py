"""Assemble the USD asset of an `AvatarAsset` and save it atomically as .usdc, .usda or .usdz.

Layout (the contract with ``ganhead validate`` and the DCC importers)::

    /<AssetId>                 SkelRoot, defaultPrim, kind=component, assetInfo, extentsHint, ganhead:* metadata,
                               variantSet LOD = lod0..lodN (each holds Geom and Looks)
      /Skel                    Skeleton (+ SkelBindingAPI and skel:animationSource when animated)
        /Anim                  SkelAnimation (only when animated)
      /Geom/Head               the skin: Mesh + SkelBindingAPI + MaterialBindingAPI, child BlendShapes
      /Geom/LeftEye, RightEye  the eyeballs (rigid on their eye joints), /Geom/Hair, /Geom/Clothing when
                               present: one Mesh per part (`pipeline.asset.split_parts`), ``ganhead:part``
      /Looks/Skin              Material: UsdPreviewSurface + albedo + normal textures; Looks/Eyes,
                               Looks/Hair, Looks/Clothing for the other parts (the LOD's shared atlas)

Before writing, every LOD is cleaned for third-party validators (`exporters.mesh_clean`), each
part gets the area-weighted normals of its own faces, blendshapes keep only the points they move
by at least ``min_offset`` (`exporters.sparse_shapes`), and the asset is turned to ``up_axis``
(`exporters.usd.up_axis`). The root carries ``extentsHint`` (lod0's box) through GeomModelAPI.

Textures are written next to the layer as ``textures/<AssetId>_<lod>_<role>.png`` (named after the
avatar, so a crowd's textures can share one folder) and referenced as ``./textures/…``; albedo
is sRGB, the normal map raw data (no sRGB chunk); a constant (flat) normal map is not written
(`exporters.textures.is_flat_normal_map`) and the material says so in ``ganhead:normalMap``.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
from pathlib import Path

import numpy as np
from pxr import Gf, Kind, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, UsdUtils, Vt

from exporters.defaults import BLENDSHAPE_WEIGHTS, UP_AXIS
from exporters.mesh_clean import clean_lod, export_parts, open_reason
from exporters.shape_sets import ShapeSets
from exporters.sparse_shapes import DEFAULT_MIN_OFFSET_M, drop_small_offsets
from exporters.textures import is_flat_normal_map, texture_file_name, texture_suffix, write_texture_once
from exporters.usd import anim as usd_anim
from exporters.usd import metadata
from exporters.usd.blendshape_split import WEIGHT_MODES, ExportShape, export_shapes, split_scales
from exporters.usd.lod_variants import author_lod_variants
from exporters.usd.material import bind_material, define_skin_material
from exporters.usd.payload import payload_name, write_interface
from exporters.usd.skel import bind_skin, define_blendshapes, define_mesh, define_skeleton
from exporters.usd.up_axis import UP_AXES, orient
from pipeline.animation.sequence import FlameSequence
from pipeline.asset import AvatarAsset, LodMesh, part_material_name, part_prim_name, restrict_to_part
from pipeline.atomic import atomic_path
from pipeline.errors import UserError

FORMATS = ("usdc", "usda", "usdz")
TEXTURE_ROLES = ("albedo", "normal")
ASSET_VERSION = "1"
PART_ATTR = "ganhead:part"  # token on every part mesh: skin, left_eye, right_eye, hair, clothing
OPEN_REASON_ATTR = "ganhead:openReason"  # string on a part mesh with boundary edges: why it is open


def resolve_format(path: Path, fmt: str | None) -> str:
    """The file format from ``fmt`` or the extension (``.usd`` → usdc)."""
    suffix = path.suffix.lower().lstrip(".")
    if fmt is None:
        if suffix == "usd":
            return "usdc"
        if suffix in FORMATS:
            return suffix
        raise UserError(f"{path}: unknown USD extension {path.suffix!r}: expected .usd, .usdc, .usda or .usdz")
    if fmt not in FORMATS:
        raise UserError(f"{path}: fmt: expected one of {FORMATS}, got {fmt!r}")
    if suffix != fmt and not (suffix == "usd" and fmt in ("usdc", "usda")):
        raise UserError(f"{path}: extension {path.suffix!r} does not match fmt={fmt!r}")
    return fmt


def _check_lod(asset_id: str, i: int, lod: LodMesh, n_joints: int) -> None:
    where = f"asset {asset_id}: lods[{i}] ({lod.name})"
    v = lod.points.shape[0] if lod.points.ndim == 2 else -1

    def need(ok: bool, field: str, expected: str, got: object) -> None:
        if not ok:
            raise UserError(f"{where}.{field}: expected {expected}, got {got}")

    need(lod.points.ndim == 2 and lod.points.shape[1] == 3 and v > 0, "points", "(V, 3) floats", lod.points.shape)
    need(bool(np.isfinite(lod.points).all()), "points", "finite values", "NaN/Inf")
    need(lod.faces.ndim == 2 and lod.faces.shape[1] == 3, "faces", "(F, 3) triangles", lod.faces.shape)
    need(
        lod.faces.size == 0 or (lod.faces.min() >= 0 and lod.faces.max() < v), "faces", f"indices < {v}", "out of range"
    )
    need(lod.uv_faces.shape == lod.faces.shape, "uv_faces", f"shape {lod.faces.shape}", lod.uv_faces.shape)
    need(lod.uvs.ndim == 2 and lod.uvs.shape[1] == 2, "uvs", "(T, 2)", lod.uvs.shape)
    need(
        lod.uv_faces.size == 0 or (lod.uv_faces.min() >= 0 and lod.uv_faces.max() < len(lod.uvs)),
        "uv_faces",
        f"indices < {len(lod.uvs)}",
        "out of range",
    )
    shape = (v, lod.joint_indices.shape[1] if lod.joint_indices.ndim == 2 else -1)
    need(
        lod.joint_indices.ndim == 2 and lod.joint_indices.shape[0] == v,
        "joint_indices",
        f"({v}, K)",
        lod.joint_indices.shape,
    )
    need(lod.joint_weights.shape == shape, "joint_weights", f"shape {shape}", lod.joint_weights.shape)
    need(
        lod.joint_indices.min() >= 0 and lod.joint_indices.max() < n_joints,
        "joint_indices",
        f"values in [0, {n_joints})",
        f"[{lod.joint_indices.min()}, {lod.joint_indices.max()}]",
    )
    sums = lod.joint_weights.sum(axis=1)
    need(
        bool(np.all(lod.joint_weights >= 0) and np.allclose(sums, 1.0, atol=1e-4)),
        "joint_weights",
        "non-negative rows summing to 1",
        f"sums in [{sums.min():.4g}, {sums.max():.4g}]",
    )
    if lod.normals is not None:
        need(lod.normals.shape == (v, 3), "normals", f"({v}, 3)", lod.normals.shape)
    seen: set[str] = set()
    for shape_ in lod.blendshapes:
        field = f"blendshapes[{shape_.name!r}]"
        need(Sdf.Path.IsValidIdentifier(shape_.name), field, "a valid USD identifier", repr(shape_.name))
        need(shape_.name not in seen, field, "a unique name", "a duplicate")
        seen.add(shape_.name)
        k = shape_.point_indices.shape[0]
        need(shape_.offsets.shape == (k, 3), field, f"offsets ({k}, 3)", shape_.offsets.shape)
        need(
            k == 0 or (shape_.point_indices.min() >= 0 and shape_.point_indices.max() < v),
            field,
            f"indices < {v}",
            "out of range",
        )
        need(bool(np.isfinite(shape_.offsets).all()), field, "finite offsets", "NaN/Inf")
    for role, tex in lod.textures.items():
        need(Path(tex).is_file(), f"textures[{role!r}]", "an existing file", str(tex))


def check_asset(asset: AvatarAsset) -> None:
    """Raise UserError (one line: asset, field, expectation) when the asset cannot be exported."""
    if not Sdf.Path.IsValidIdentifier(asset.asset_id):
        raise UserError(f"asset_id: expected a valid USD prim name ([A-Za-z_][A-Za-z0-9_]*), got {asset.asset_id!r}")
    if not asset.lods:
        raise UserError(f"asset {asset.asset_id}: lods: expected at least one LOD")
    skel = asset.skeleton
    n_joints = len(skel.joint_names)
    if skel.bind_transforms.shape != (n_joints, 4, 4) or skel.rest_transforms.shape != (n_joints, 4, 4):
        raise UserError(f"asset {asset.asset_id}: skeleton: expected ({n_joints}, 4, 4) bind and rest transforms")
    names = [lod.name for lod in asset.lods]
    if len(set(names)) != len(names) or not all(Sdf.Path.IsValidIdentifier(n) for n in names):
        raise UserError(
            f"asset {asset.asset_id}: lods: expected unique LOD names that are USD identifiers, got {names}"
        )
    for i, lod in enumerate(asset.lods):
        _check_lod(asset.asset_id, i, lod, n_joints)


def _write_textures(
    asset_id: str, lod: LodMesh, folder: Path, albedo_jpeg_quality: int | None = None, normal_map: bool = True
) -> dict[str, str]:
    """Copy the LOD's maps into ``folder/textures``; role → ``./textures/…`` (a flat normal map is left out)."""
    rel: dict[str, str] = {}
    for role in TEXTURE_ROLES:
        src = lod.textures.get(role)
        if src is None or (role == "normal" and (not normal_map or is_flat_normal_map(Path(src)))):
            continue
        name = texture_file_name(asset_id, lod.name, role, texture_suffix(role, albedo_jpeg_quality))
        write_texture_once(
            Path(src), folder / "textures" / name, "sRGB" if role == "albedo" else "raw", albedo_jpeg_quality or 90
        )
        rel[role] = f"./textures/{name}"
    return rel


def build_stage(
    asset: AvatarAsset,
    layer_dir: Path,
    blendshape_weights: str = BLENDSHAPE_WEIGHTS,
    animation: FlameSequence | None = None,
    file_name: str | None = None,
    up_axis: str = UP_AXIS,
    min_offset: float = DEFAULT_MIN_OFFSET_M,
    shape_sets: ShapeSets | None = None,
    albedo_jpeg_quality: int | None = None,
    normal_map_lods: int | None = None,
) -> Usd.Stage:
    """Author the whole asset into an in-memory stage; textures go to ``layer_dir/textures``.

    Args:
        asset: the avatar (checked with `check_asset`).
        layer_dir: the folder the layer will be saved in (texture paths are relative to it).
        blendshape_weights: ``split`` (DCC-safe, default) or ``signed``.
        animation: a FLAME sequence to author as ``/<AssetId>/Skel/Anim``, or None.
        file_name: the delivered file's name, for ``assetInfo.identifier`` (default ``<AssetId>.usd``).
        up_axis: ``Y`` (the asset frame) or ``Z`` (rotated +90° about X; Omniverse, Isaac Sim).
        min_offset: metres; blendshape offsets shorter than this (at file weight 1) are not written.
        shape_sets: which blendshape sets each LOD carries (`exporters.shape_sets`); None: all.
        albedo_jpeg_quality: deliver the albedo as ``…_albedo.jpg`` at this JPEG quality; None: PNG.
        normal_map_lods: only the first this many LODs get their normal map (the others shade with
            their mesh normals; ``ganhead:normalMap = flat``); None: every LOD.

    Returns:
        the stage (not yet saved).
    """
    check_asset(asset)
    if blendshape_weights not in WEIGHT_MODES:
        raise UserError(f"blendshape_weights: expected one of {WEIGHT_MODES}, got {blendshape_weights!r}")
    if up_axis not in UP_AXES:
        raise UserError(f"up_axis: expected one of {UP_AXES}, got {up_axis!r}")
    if not min_offset >= 0:
        raise UserError(f"min_offset: expected a non-negative length in metres, got {min_offset!r}")
    metadata.register_schema()
    asset = orient(dataclasses.replace(asset, lods=[clean_lod(lod) for lod in asset.lods]), up_axis)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z if up_axis == "Z" else UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)

    root_path = Sdf.Path.absoluteRootPath.AppendChild(asset.asset_id)
    root = UsdSkel.Root.Define(stage, root_path)
    prim = root.GetPrim()
    stage.SetDefaultPrim(prim)
    model = Usd.ModelAPI(prim)
    model.SetKind(Kind.Tokens.component)
    model.SetAssetName(asset.asset_id)
    model.SetAssetIdentifier(Sdf.AssetPath(f"./{file_name or asset.asset_id + '.usd'}"))
    model.SetAssetVersion(ASSET_VERSION)
    metadata.write_avatar_metadata(
        prim, asset.asset_id, asset.metadata, blendshape_weights, asset.rig_maps, min_offset=min_offset
    )
    lo, hi = asset.lods[0].points.min(axis=0), asset.lods[0].points.max(axis=0)
    UsdGeom.ModelAPI.Apply(prim).SetExtentsHint(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))

    skel_path = root_path.AppendChild("Skel")
    skel = define_skeleton(stage, skel_path, asset.skeleton)

    anim_weights = usd_anim.source_weights(animation) if animation is not None else None
    written: dict[str, list[ExportShape]] = {}
    sets = shape_sets or ShapeSets()
    for i, lod in enumerate(asset.lods):
        shapes = sets.select(lod.blendshapes, i)
        scales = split_scales(shapes, asset.rig_maps, anim_weights) if blendshape_weights == "split" else None
        written[lod.name] = drop_small_offsets(export_shapes(shapes, blendshape_weights, scales), min_offset)

    def author(index: int, name: str) -> None:
        lod = asset.lods[index]
        textures = _write_textures(
            asset.asset_id, lod, layer_dir, albedo_jpeg_quality, normal_map_lods is None or index < normal_map_lods
        )
        geom = root_path.AppendChild("Geom")
        looks = root_path.AppendChild("Looks")
        stage.DefinePrim(geom, "Scope")
        stage.DefinePrim(looks, "Scope")
        materials: dict[str, UsdShade.Material] = {}
        for piece in export_parts(lod):
            mesh = define_mesh(stage, geom.AppendChild(part_prim_name(piece.part)), piece.mesh)
            binding = bind_skin(mesh, skel_path, piece.mesh)
            # a shape with no point of this part left after the sparse bound is not this part's
            shapes = [s for s in restrict_to_part(written[name], lod, piece) if len(s.point_indices)]
            define_blendshapes(binding, shapes)
            mesh.GetPrim().CreateAttribute(PART_ATTR, Sdf.ValueTypeNames.Token, custom=True).Set(piece.part)
            reason = open_reason(lod, piece, (asset.metadata.get("open_parts") or {}).get(piece.part))
            if reason is not None:
                mesh.GetPrim().CreateAttribute(OPEN_REASON_ATTR, Sdf.ValueTypeNames.String, custom=True).Set(reason)
            look = part_material_name(piece.part)
            if look not in materials:
                materials[look] = define_skin_material(
                    stage,
                    looks.AppendChild(look),
                    textures.get("albedo"),
                    textures.get("normal"),
                    flat_normal="normal" in lod.textures and "normal" not in textures,
                )
            bind_material(mesh.GetPrim(), materials[look])

    author_lod_variants(prim, [lod.name for lod in asset.lods], author)

    if animation is not None:
        shapes = written[asset.lods[0].name]
        anim_path = skel_path.AppendChild("Anim")
        usd_anim.write_skel_animation(
            stage,
            anim_path,
            asset.skeleton.joint_paths,
            asset.skeleton.rest_transforms,
            animation,
            [s.name for s in shapes],
            [s.source for s in shapes],
            [s.scale for s in shapes],
            blendshape_weights,
            where=f"asset {asset.asset_id}: animation",
        )
        usd_anim.bind_animation(skel.GetPrim(), anim_path)
    return stage


def save_stage(stage: Usd.Stage, path: Path, fmt: str) -> Path:
    """Export the root layer atomically (temporary name in the same folder, then rename).

    Args:
        stage: the in-memory stage.
        path: the final file (``.usd``/``.usdc``/``.usda``).
        fmt: ``usdc`` or ``usda``.

    Returns:
        ``path``.
    """
    args = {"format": fmt} if path.suffix.lower() == ".usd" else {}
    with atomic_path(path, suffix=path.suffix) as tmp:  # USD picks the file format from the suffix
        if not stage.GetRootLayer().Export(str(tmp), args=args):
            raise OSError(f"{path}: USD export failed")
    return path


def write_asset(
    asset: AvatarAsset,
    path: Path,
    blendshape_weights: str = BLENDSHAPE_WEIGHTS,
    animation: FlameSequence | None = None,
    fmt: str | None = None,
    up_axis: str = UP_AXIS,
    min_offset: float = DEFAULT_MIN_OFFSET_M,
    shape_sets: ShapeSets | None = None,
    albedo_jpeg_quality: int | None = None,
    normal_map_lods: int | None = None,
    payload: bool = False,
) -> Path:
    """Write the asset file (and its ``textures/``; with ``payload`` also ``<stem>_payload.<ext>`` under an
    interface layer, `exporters.usd.payload`); see `exporters.usd.export_usd`."""
    path = Path(path)
    fmt = resolve_format(path, fmt)
    path.parent.mkdir(parents=True, exist_ok=True)

    def build(folder: Path) -> Usd.Stage:  # the stage, its textures written under ``folder``
        return build_stage(
            asset,
            folder,
            blendshape_weights,
            animation,
            path.name,
            up_axis,
            min_offset,
            shape_sets,
            albedo_jpeg_quality,
            normal_map_lods,
        )

    if fmt != "usdz":
        stage = build(path.parent)
        if not payload:
            return save_stage(stage, path, fmt)
        save_stage(stage, path.parent / payload_name(path), fmt)
        return write_interface(stage, path, payload_name(path), fmt)
    staging = Path(tempfile.mkdtemp(prefix=f".{path.stem}.", dir=path.parent))
    try:
        stage = build(staging)
        inner = staging / f"{path.stem}.usdc"
        if payload:
            save_stage(stage, staging / payload_name(inner), "usdc")
            write_interface(stage, inner, payload_name(inner), "usdc")
        else:
            save_stage(stage, inner, "usdc")
        with atomic_path(path, suffix=".usdz") as tmp:
            if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(inner)), str(tmp)):
                raise OSError(f"{path}: usdz packaging failed")
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return path
