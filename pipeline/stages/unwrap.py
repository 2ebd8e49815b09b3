"""``unwrap``: a UV atlas per LOD, charted and packed by xatlas for that LOD's texture size.

`pipeline.geometry.uv.unwrap` on every LOD of the ``lods``
artifact. The atlas depends on the texture size (charts are packed at most that many texels
wide, with ``bake.padding`` texels between them), which is why a change of ``bake.texture_sizes``
or ``bake.padding`` reruns this stage and everything after it, and nothing before.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import Field

from pipeline.runner.stage import Artifact, Stage, StageContext, StageSettings, shared_field
from pipeline.stages.bake import BakeSettings, TextureSizes


def _max_chart_fraction() -> float | None:
    from pipeline.geometry.uv import DEFAULT_MAX_CHART_FRACTION  # imported only when settings are made: xatlas

    return DEFAULT_MAX_CHART_FRACTION


class UnwrapSettings(StageSettings):
    """Settings of `UnwrapStage`: the ``bake`` section's sizes and padding, and the chart bound."""

    texture_sizes: TextureSizes = shared_field(BakeSettings, "texture_sizes")
    padding: int = shared_field(BakeSettings, "padding")
    max_chart_fraction: float | None = Field(
        default_factory=_max_chart_fraction,
        gt=0.0,
        le=1.0,
        description="Largest chart as a share of a LOD's area, for LODs over 20k faces; None: unbounded.",
    )


class UnwrapStage(Stage):
    """Chart and pack a UV atlas for every LOD (xatlas), sized for its texture."""

    name = "unwrap"
    version = 1
    Settings = UnwrapSettings
    inputs = ("lods",)
    outputs = ("uvs",)

    @classmethod
    def settings_from_config(cls, config: Any) -> UnwrapSettings:
        bake = config.section("bake")
        return UnwrapSettings(texture_sizes=list(bake.texture_sizes), padding=bake.padding)

    def run(self, inputs: Mapping[str, Artifact], settings: UnwrapSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.geometry.uv import unwrap
        from pipeline.runner.stage import StageFailed
        from pipeline.stages._artifacts import load_lods, save_uvs

        lods = load_lods(inputs["lods"])
        if len(lods) != len(settings.texture_sizes):
            raise StageFailed(
                f"{len(lods)} LODs but {len(settings.texture_sizes)} texture sizes (bake.texture_sizes: one per LOD)"
            )
        layouts = [
            unwrap(level.points, level.faces, size, settings.padding, max_chart_fraction=settings.max_chart_fraction)
            for level, size in zip(lods, settings.texture_sizes, strict=True)
        ]
        facts = save_uvs(ctx.output_dir("uvs"), [level.name for level in lods], layouts)
        return {"uvs": {"lods": facts}}
