"""``lod``: levels of detail of the canonical surface, per-part quadric simplification to ``lod.faces``.

`pipeline.geometry.lod.build_lods` on the ``surface`` artifact: every part (skin, eyes) is
simplified on its own, the budget shared by area; each LOD keeps its vertex maps back to the
full-resolution surface. Model frame. Pure geometry: the model is not used.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from pydantic import Field

from pipeline.config import config_field
from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings
from pipeline.stages.extract import _geometry_default

if TYPE_CHECKING:
    from pipeline.config import Config


class LodSettings(StageSettings):
    """Settings of `LodStage`."""

    faces: list[int] = config_field("lod.faces")
    min_part_faces: int = Field(
        default_factory=lambda: _geometry_default("lod", "MIN_PART_FACES"),
        ge=4,
        description="Triangles each part keeps at least, per LOD.",
    )


class LodStage(Stage):
    """Simplify the canonical surface to each LOD's triangle budget, part by part."""

    name = "lod"
    version = 1
    Settings = LodSettings
    inputs = ("surface",)
    outputs = ("lods",)

    @classmethod
    def settings_from_config(cls, config: Config) -> LodSettings:
        return LodSettings(faces=list(config.lod.faces))

    def run(self, inputs: Mapping[str, Artifact], settings: LodSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.geometry.lod import build_lods
        from pipeline.stages._artifacts import load_surface, save_lods

        arrays, facts = load_surface(inputs["surface"])
        lods = build_lods(
            arrays["points"],
            arrays["faces"],
            arrays["part_ids"],
            facts["part_names"],
            settings.faces,
            min_part_faces=settings.min_part_faces,
        )
        return {"lods": {"lods": save_lods(ctx.output_dir("lods"), lods)}}
