"""``export``: the avatar as production files, laid out as ``OUT/<id>/`` will hold them.

``<id>.usdc`` (or ``.usda``/``.usdz``: ``export.usd.format``) with every LOD in the ``LOD``
variant set and ``textures/<id>_<lod>_<role>.png``, written by `exporters.usd.export_usd`; when
``export.gltf`` is on, one glTF binary per LOD by `exporters.gltf.export_glb`: ``<id>.glb`` (lod0)
and ``<id>_lod1.glb`` … (the glTF delivery has every LOD as its own file; MSFT_lod is not used,
since Blender and Godot ignore it). The glbs reference the same texture files unless
``export.gltf_embed_textures`` asks for self-contained files. Both exporters write byte-stable
files, so the artifact hash is a content hash of what is delivered. The files meta records the
bytes per LOD and format (`lod_bytes`), which the manifest carries.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Literal

from pydantic import Field

from pipeline.config import config_field
from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings

if TYPE_CHECKING:
    from pipeline.config import Config


class ExportSettings(StageSettings):
    """Settings of `ExportStage`."""

    usd_format: Literal["usdc", "usda", "usdz"] = config_field("export.usd.format")
    blendshape_weights: Literal["split", "signed"] = Field(
        "split", description="Blendshape weight mode (export.usd.blendshape_weights), for USD and glTF."
    )
    gltf: bool = config_field("export.gltf")
    up_axis: Literal["Y", "Z"] = config_field("export.usd.up_axis")
    usd_payload: bool = config_field("export.usd.payload")
    gltf_embed_textures: bool = config_field("export.gltf_embed_textures")
    gltf_quantize: bool = config_field("export.gltf_quantize")
    gltf_sparse_morphs: bool = config_field("export.gltf_sparse_morphs")
    blendshape_min_offset_mm: float = config_field("export.blendshape_min_offset_mm")
    usd_blendshapes: dict[str, int] = Field(
        default_factory=lambda: {"expression": 1, "pose": 1, "arkit": 0},
        description="LODs carrying each blendshape set in the USD asset (export.usd_blendshapes).",
    )
    gltf_blendshapes: dict[str, int] = Field(
        default_factory=lambda: {"expression": 0, "pose": 0, "arkit": 1},
        description="LODs carrying each morph-target set in the glbs (export.gltf_blendshapes).",
    )
    pose_min_peak_mm: float = config_field("export.pose_min_peak_mm")
    albedo_jpeg_quality: int | None = config_field("export.albedo_jpeg_quality")
    normal_map_lods: int = config_field("export.normal_map_lods")


class ExportStage(Stage):
    """Write the asset as USD (UsdSkel, LOD variants, textures) and glTF binary."""

    name = "export"
    version = 4
    Settings = ExportSettings
    inputs = ("asset",)
    outputs = ("files",)
    publish = ("files",)

    @classmethod
    def settings_from_config(cls, config: Config) -> ExportSettings:
        usd = config.export.usd
        return ExportSettings(
            usd_format=usd.format,
            blendshape_weights=usd.blendshape_weights,
            gltf=config.export.gltf,
            up_axis=usd.up_axis,
            usd_payload=usd.payload,
            gltf_embed_textures=config.export.gltf_embed_textures,
            gltf_quantize=config.export.gltf_quantize,
            gltf_sparse_morphs=config.export.gltf_sparse_morphs,
            blendshape_min_offset_mm=config.export.blendshape_min_offset_mm,
            usd_blendshapes=config.export.usd_blendshapes.model_dump(),
            gltf_blendshapes=config.export.gltf_blendshapes.model_dump(),
            pose_min_peak_mm=config.export.pose_min_peak_mm,
            albedo_jpeg_quality=config.export.albedo_jpeg_quality,
            normal_map_lods=config.export.normal_map_lods,
        )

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
            folder / f"{aid}.{settings.usd_format}",
            blendshape_weights=settings.blendshape_weights,
            up_axis=settings.up_axis,
            min_offset=min_offset,
            shape_sets=ShapeSets(settings.usd_blendshapes, peak),
            albedo_jpeg_quality=settings.albedo_jpeg_quality,
            normal_map_lods=settings.normal_map_lods,
            payload=settings.usd_payload and settings.usd_format != "usdz",
        )
        glbs: dict[str, str] = {}
        if settings.gltf:
            for i, lod in enumerate(asset.lods):
                glb = export_glb(
                    asset,
                    folder / (f"{aid}.glb" if i == 0 else f"{aid}_{lod.name}.glb"),
                    lod=lod.name,
                    blendshape_weights=settings.blendshape_weights,
                    embed_textures=settings.gltf_embed_textures,
                    min_offset=min_offset,
                    quantize=settings.gltf_quantize,
                    shape_sets=ShapeSets(settings.gltf_blendshapes, peak),
                    albedo_jpeg_quality=settings.albedo_jpeg_quality,
                    normal_map=i < settings.normal_map_lods,
                    sparse_morphs=settings.gltf_sparse_morphs,
                )
                glbs[lod.name] = glb.relative_to(folder).as_posix()
        usd_bytes = usd_lod_bytes(usd) if settings.usd_format != "usdz" else {}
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
