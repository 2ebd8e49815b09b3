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
from typing import Literal

from pydantic import Field

from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings


class UsdExportSettings(StageSettings):
    """USD output."""

    format: Literal["usdc", "usda", "usdz"] = Field("usdc", description="USD file format of the asset.")
    blendshape_weights: Literal["split", "signed"] = Field(
        "split",
        description="split: each signed FLAME shape becomes _pos/_neg shapes with weights in [0, 1] "
        "(DCC-safe); "
        "signed: one shape with signed weights.",
    )
    up_axis: Literal["Y", "Z"] = Field(
        "Y",
        description="Y: the asset frame (Y up, face +Z, like glTF); Z: rotated +90 deg about X for Omniverse and "
        "Isaac Sim (points, normals, blendshapes, skeleton and animation alike). The glb stays Y up.",
    )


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
        description="KHR_mesh_quantization: morph-target displacements as normalised int16 (0.03 mm steps, "
        "half the bytes of the glb's largest part). On by default because Blender 5.0.1's importer reads it "
        "(tested in CI); turn off for loaders without the extension.",
    )
    blendshape_min_offset_mm: float = Field(
        0.05,
        ge=0.0,
        le=10.0,
        description="Sparse blendshapes: a point is written in a shape only if it moves at least this much (mm) "
        "at weight 1; stated in every file (ganhead:blendshapeMinOffset, asset.extras.ganhead) and checked by "
        "ganhead validate. 0 keeps every non-zero offset.",
    )


class ExportStage(Stage):
    """Write the asset as USD (UsdSkel, LOD variants, textures) and glTF binary."""

    name = "export"
    version = 3
    Settings = ExportSettings
    section = "export"
    inputs = ("asset",)
    outputs = ("files",)
    publish = ("files",)

    def run(self, inputs: Mapping[str, Artifact], settings: ExportSettings, ctx: StageContext) -> dict[str, dict]:
        from PIL import Image

        from exporters.gltf import export_glb
        from exporters.sizes import delivery_bytes, usd_lod_bytes
        from exporters.usd import export_usd
        from pipeline.runner.asset_io import load_asset

        asset = load_asset(inputs["asset"].path)
        folder = ctx.output_dir("files")
        aid = ctx.avatar.id
        min_offset = settings.blendshape_min_offset_mm * 1e-3
        usd = export_usd(
            asset,
            folder / f"{aid}.{settings.usd.format}",
            blendshape_weights=settings.usd.blendshape_weights,
            up_axis=settings.usd.up_axis,
            min_offset=min_offset,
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
                )
                glbs[lod.name] = glb.relative_to(folder).as_posix()
        usd_bytes = usd_lod_bytes(usd) if settings.usd.format != "usdz" else {}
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
                "glb": glbs.get(asset.lods[0].name),
                "glb_lods": list(glbs.values()),
                "lods": lods,
                "bytes": delivery_bytes(folder),
                "content_hash": asset.content_hash(),
            }
        }
