"""Source stages: where each avatar comes from.

``head`` (``source.mode: head``): the FLAME-layout head model itself, with a random identity β
and skin tone drawn from the avatar's seed, turned into a rigged, textured `AvatarAsset` by
`pipeline.head_asset.head_asset` (lod0 is the model's own mesh; every ``lod.faces`` budget
below it adds a decimated LOD; each LOD's textures take the ``bake.texture_sizes`` entry of its
``lod.faces`` budget, lod0 the first, as in every mode). It needs no checkpoint. The GANHead source
stages are `pipeline.stages.sample`, `pipeline.stages.fit` and `pipeline.stages.codes_file`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import Field

from pipeline.runner.stage import AVATAR, Artifact, Stage, StageContext, StageSettings, shared_field
from pipeline.stages.bake import BakeSettings, TextureSizes
from pipeline.stages.lod import LodBudgets, LodSettings


class HeadSettings(StageSettings):
    """Settings of `HeadStage`: the ``lod`` section's budgets and the ``bake`` section's sizes."""

    lod_faces: LodBudgets = shared_field(LodSettings, "faces")
    texture_sizes: TextureSizes = shared_field(BakeSettings, "texture_sizes")
    n_betas: int = Field(100, ge=1, le=300, description="Identity coefficients β drawn from N(0, I).")


class HeadStage(Stage):
    """Build an avatar from the head model: identity and skin tone from its seed, LODs, UVs, textures, rig."""

    name = "head"
    version = 5
    Settings = HeadSettings
    inputs = (AVATAR,)
    outputs = ("asset",)

    @classmethod
    def settings_from_config(cls, config: Any) -> HeadSettings:
        lod, bake = config.section("lod"), config.section("bake")
        return HeadSettings(lod_faces=list(lod.faces), texture_sizes=list(bake.texture_sizes))

    def run(self, inputs: Mapping[str, Artifact], settings: HeadSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.head_asset import head_asset
        from pipeline.model.skin_tones import skin_tone
        from pipeline.runner.asset_io import save_asset

        folder = ctx.output_dir("asset")
        tone = skin_tone(ctx.avatar.seed)
        asset = head_asset(
            ctx.resource("head_model"),
            folder / "textures",
            asset_id=ctx.avatar.id,
            betas_seed=ctx.avatar.seed,
            n_betas=settings.n_betas,
            lod_face_budgets=settings.lod_faces,
            texture_sizes=settings.texture_sizes,
            skin_tone=tone,
        )
        save_asset(asset, folder)
        return {
            "asset": {
                "content_hash": asset.content_hash(),
                "latent_hash": asset.metadata["latent_hash"],
                "skin_tone": list(tone),
                "lods": [{"name": lod.name, "points": lod.n_points, "faces": lod.n_faces} for lod in asset.lods],
            }
        }
