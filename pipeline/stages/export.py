"""``export``: the avatar as production files, laid out as ``OUT/<id>/`` will hold them.

``<id>.usdc`` (or ``.usda``/``.usdz``: ``export.usd.format``), an interface layer over
``<id>_payload.usdc`` (``export.usd.payload``) with every LOD in the ``LOD`` variant set, and
``textures/<id>_<lod>_<role>.jpg|png``, written by `exporters.usd.export_usd`; when
``export.gltf`` is on, one glTF binary per LOD by `exporters.gltf.export_glb`: ``<id>.glb`` (lod0)
and ``<id>_lod1.glb`` … (the glTF delivery has every LOD as its own file; MSFT_lod is not used,
since Blender and Godot ignore it). The glbs reference the same texture files unless
``export.gltf_embed_textures`` asks for self-contained files. Both exporters write byte-stable
files, so the artifact hash is a content hash of what is delivered. The files meta records the
bytes per LOD and format (`lod_bytes`), which the manifest carries.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

from pydantic import Field

from exporters.defaults import BLENDSHAPE_WEIGHTS, UP_AXIS
from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings


class UsdExportSettings(StageSettings):
    """USD output."""

    format: Literal["usdc", "usda", "usdz"] = Field("usdc", description="USD file format of the asset.")
    blendshape_weights: Literal["split", "signed"] = Field(
        BLENDSHAPE_WEIGHTS,
        description="split: each signed FLAME shape becomes _pos/_neg shapes with weights in [0, 1] "
        "(DCC-safe); "
        "signed: one shape with signed weights.",
    )
    up_axis: Literal["Y", "Z"] = Field(
        UP_AXIS,
        description="Y: the asset frame (Y up, face +Z, like glTF); Z: rotated +90 deg about X for Omniverse and "
        "Isaac Sim (points, normals, blendshapes, skeleton and animation alike). The glb stays Y up.",
    )
    payload: bool = Field(
        True,
        description="<id>.usdc is a light interface layer (kind, assetInfo, extentsHint) whose root carries a payload "
        "to <id>_payload.usdc, the full asset: a crowd or DCC opens it unloaded without reading any geometry. false: "
        "one file.",
    )


class BlendshapeLods(StageSettings):
    """How many LODs, finest first, carry each blendshape set (0: none; a LOD without a set still skins)."""

    expression: int = Field(1, ge=0, le=8, description="FLAME expression shapes exp_00..49 (_pos/_neg when split).")
    pose: int = Field(1, ge=0, le=8, description="FLAME pose correctives pose_00..35 (see export.pose_min_peak_mm).")
    arkit: int = Field(1, ge=0, le=8, description="The 52 ARKit shapes (jaw and eye rotations baked in).")


def _usd_blendshape_lods() -> BlendshapeLods:
    return BlendshapeLods(expression=1, pose=1, arkit=0)


def _gltf_blendshape_lods() -> BlendshapeLods:
    return BlendshapeLods(expression=0, pose=0, arkit=1)


class ExportSettings(StageSettings):
    """Asset files to write."""

    usd: UsdExportSettings = Field(default_factory=UsdExportSettings, description="USD output.")
    gltf: bool = Field(
        True, description="Also write glTF 2.0 binaries for engines: <id>.glb (lod0) and <id>_lod1.glb ... per LOD."
    )
    gltf_embed_textures: bool = Field(
        False,
        description="Store the maps inside every glb (self-contained files) instead of referencing the "
        "textures/ files the USD asset uses (each map then stored once per delivery).",
    )
    gltf_quantize: bool = Field(
        True,
        description="KHR_mesh_quantization: morph-target displacements as normalised int16 (0.03 mm steps), normals "
        "and tangents as int8, UVs and skin weights as uint16, joints as uint8 (36 bytes a vertex instead of 72). On "
        "by default because Blender 5.0.1 and three.js read it (tested in CI); Godot 3 does not (see "
        "gltf_sparse_morphs).",
    )
    gltf_sparse_morphs: bool = Field(
        True,
        description="Morph targets as glTF sparse accessors (only the points they move). Godot 3.2.3's importer reads "
        "sparse and quantised morph targets as zero displacement (measured in CI): for Godot 3 set this and "
        "gltf_quantize to false (dense float targets, several times the bytes).",
    )
    blendshape_min_offset_mm: float = Field(
        0.05,
        ge=0.0,
        le=10.0,
        description="Sparse blendshapes: a point is written in a shape only if it moves at least this much (mm) "
        "at weight 1; stated in every file (ganhead:blendshapeMinOffset, asset.extras.ganhead) and checked by "
        "ganhead validate. 0 keeps every non-zero offset.",
    )
    usd_blendshapes: BlendshapeLods = Field(
        default_factory=_usd_blendshape_lods,
        description="Blendshape sets of the USD asset per LOD. Default: the FLAME rig (expressions and pose "
        "correctives, what `ganhead animate` drives) on lod0; coarser LODs skin without shapes.",
    )
    gltf_blendshapes: BlendshapeLods = Field(
        default_factory=_gltf_blendshape_lods,
        description="Morph-target sets of the glbs per LOD. Default: the ARKit-52 shapes (what face capture drives "
        "in engines) on lod0.",
    )
    pose_min_peak_mm: float = Field(
        1.0,
        ge=0.0,
        le=100.0,
        description="A pose corrective is written only if it moves some point by at least this much (mm) at the "
        "pose feature's full reach; leaving one out moves no point by more at any pose. 0 keeps every one.",
    )
    albedo_jpeg_quality: int | None = Field(
        85,
        ge=1,
        le=100,
        description="Deliver the albedo maps as baseline JPEG at this quality (a third of the PNG's bytes); null: "
        "PNG. Normal maps are always lossless PNG.",
    )
    normal_map_lods: int = Field(
        2,
        ge=0,
        le=8,
        description="How many LODs, finest first, get their normal map; coarser ones shade with their mesh normals "
        "(the material says flat). Default: lod0 and lod1.",
    )


class ExportStage(Stage):
    """Write the asset as USD (UsdSkel, LOD variants, textures) and glTF binary."""

    name = "export"
    version = 4
    Settings = ExportSettings
    section = "export"
    inputs = ("asset",)
    outputs = ("files",)
    publish = ("files",)

    def run(self, inputs: Mapping[str, Artifact], settings: ExportSettings, ctx: StageContext) -> dict[str, dict]:
        from PIL import Image

        from exporters.gltf import export_glb
        from exporters.shape_sets import ShapeSets
        from exporters.sizes import delivery_bytes, usd_lod_bytes
        from exporters.usd import export_usd
        from exporters.usd.payload import payload_name
        from pipeline.runner.asset_io import load_asset

        asset = load_asset(inputs["asset"].path)
        folder = ctx.output_dir("files")
        aid = ctx.avatar.id
        min_offset = settings.blendshape_min_offset_mm * 1e-3
        peak = settings.pose_min_peak_mm * 1e-3
        usd = export_usd(
            asset,
            folder / f"{aid}.{settings.usd.format}",
            blendshape_weights=settings.usd.blendshape_weights,
            up_axis=settings.usd.up_axis,
            min_offset=min_offset,
            shape_sets=ShapeSets(settings.usd_blendshapes.model_dump(), peak),
            albedo_jpeg_quality=settings.albedo_jpeg_quality,
            normal_map_lods=settings.normal_map_lods,
            payload=settings.usd.payload and settings.usd.format != "usdz",
        )
        glbs: dict[str, str] = {}
        if settings.gltf:
            for i, lod in enumerate(asset.lods):
                glb = export_glb(
                    asset,
                    folder / (f"{aid}.glb" if i == 0 else f"{aid}_{lod.name}.glb"),
                    lod=lod.name,
                    blendshape_weights=settings.usd.blendshape_weights,
                    embed_textures=settings.gltf_embed_textures,
                    min_offset=min_offset,
                    quantize=settings.gltf_quantize,
                    shape_sets=ShapeSets(settings.gltf_blendshapes.model_dump(), peak),
                    albedo_jpeg_quality=settings.albedo_jpeg_quality,
                    normal_map=i < settings.normal_map_lods,
                    sparse_morphs=settings.gltf_sparse_morphs,
                )
                glbs[lod.name] = glb.relative_to(folder).as_posix()
        usd_bytes = usd_lod_bytes(usd) if settings.usd.format != "usdz" else {}
        payload_file = payload_name(usd)
        lods = []
        for lod in asset.lods:
            albedo = lod.textures.get("albedo")
            size = None
            if albedo is not None:
                with Image.open(albedo) as img:
                    size = img.size[0]
            textures = sorted((folder / "textures").glob(f"{aid}_{lod.name}_*"))
            lod_bytes = {
                "usd": usd_bytes.get(lod.name, 0),
                "glb": (folder / glbs[lod.name]).stat().st_size if lod.name in glbs else 0,
                "textures": sum(t.stat().st_size for t in textures),
            }
            lods.append(
                {
                    "name": lod.name,
                    "points": lod.n_points,
                    "faces": lod.n_faces,
                    "texture_size": size,
                    "bytes": lod_bytes,
                }
            )
        return {
            "files": {
                "usd": usd.relative_to(folder).as_posix(),
                "usd_payload": payload_file if (folder / payload_file).is_file() else None,
                "glb": glbs.get(asset.lods[0].name),
                "glb_lods": list(glbs.values()),
                "lods": lods,
                "bytes": delivery_bytes(folder),
                "content_hash": asset.content_hash(),
            }
        }
