"""``lod``: levels of detail of the canonical surface, per-part quadric simplification to ``lod.faces``.

`pipeline.geometry.lod.build_lods` on the ``surface`` artifact: every part (skin, eyes) is
simplified on its own, the budget shared by area; each LOD keeps its vertex maps back to the
full-resolution surface. Model frame. Pure geometry: the model is not used.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated

from pydantic import AfterValidator, Field

from pipeline.runner.stage import Artifact, ConfigFieldError, Stage, StageContext, StageSettings


def _decreasing_budgets(values: list[int]) -> list[int]:
    for i, n in enumerate(values):
        if n < 16:
            raise ConfigFieldError(f"[{i}]", f"must be at least 16 triangles (got {n})")
        if i and n >= values[i - 1]:
            raise ConfigFieldError(f"[{i}]", f"must be smaller than lod.faces[{i - 1}] (got {n} >= {values[i - 1]})")
    return values


# triangle budgets per LOD, finest first; the checks travel with the type (`shared_field`)
LodBudgets = Annotated[list[int], Field(min_length=1, max_length=8), AfterValidator(_decreasing_budgets)]


def _min_part_faces() -> int:
    from pipeline.geometry.lod import MIN_PART_FACES  # imported only when settings are made: scipy

    return MIN_PART_FACES


class LodSettings(StageSettings):
    """Levels of detail."""

    faces: LodBudgets = Field(
        default_factory=lambda: [30000, 10000, 3000, 800],
        description="Triangle budget per LOD, strictly decreasing (lod0 first).",
    )
    min_part_faces: int = Field(
        default_factory=_min_part_faces, ge=4, description="Triangles each part keeps at least, per LOD."
    )


class LodStage(Stage):
    """Simplify the canonical surface to each LOD's triangle budget, part by part."""

    name = "lod"
    version = 1
    Settings = LodSettings
    section = "lod"
    inputs = ("surface",)
    outputs = ("lods",)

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
