"""``export``: the avatar as production files, laid out as ``OUT/<id>/`` will hold them.

``<id>.usdc`` (or ``.usda``/``.usdz``: ``export.usd.format``) with every LOD in the ``LOD``
variant set and ``textures/``, written by `exporters.usd.export_usd`; ``<id>.glb`` (lod0, for
engines) by `exporters.gltf.export_glb` when ``export.gltf`` is on. Both exporters write
byte-stable files, so the artifact hash is a content hash of what is delivered.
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


class ExportStage(Stage):
    """Write the asset as USD (UsdSkel, LOD variants, textures) and glTF binary."""

    name = "export"
    version = 2
    Settings = ExportSettings
    inputs = ("asset",)
    outputs = ("files",)
    publish = ("files",)

    @classmethod
    def settings_from_config(cls, config: Config) -> ExportSettings:
        usd = config.export.usd
        return ExportSettings(usd_format=usd.format, blendshape_weights=usd.blendshape_weights, gltf=config.export.gltf)

    def run(self, inputs: Mapping[str, Artifact], settings: ExportSettings, ctx: StageContext) -> dict[str, dict]:
        from PIL import Image

        from exporters.gltf import export_glb
        from exporters.usd import export_usd
        from pipeline.runner.asset_io import load_asset

        asset = load_asset(inputs["asset"].path)
        folder = ctx.output_dir("files")
        aid = ctx.avatar.id
        usd = export_usd(asset, folder / f"{aid}.{settings.usd_format}", blendshape_weights=settings.blendshape_weights)
        glb = (
            export_glb(asset, folder / f"{aid}.glb", blendshape_weights=settings.blendshape_weights)
            if settings.gltf
            else None
        )
        lods = []
        for lod in asset.lods:
            albedo = lod.textures.get("albedo")
            size = None
            if albedo is not None:
                with Image.open(albedo) as img:
                    size = img.size[0]
            lods.append({"name": lod.name, "points": lod.n_points, "faces": lod.n_faces, "texture_size": size})
        return {
            "files": {
                "usd": usd.relative_to(folder).as_posix(),
                "glb": None if glb is None else glb.relative_to(folder).as_posix(),
                "lods": lods,
                "content_hash": asset.content_hash(),
            }
        }
