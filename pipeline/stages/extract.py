"""``extract``: the avatar's canonical surface, MISE + marching cubes of the model's occupancy.

G at D(x, β) (`pipeline.build.fields.ganhead_fields` of the checkpoint's model and the avatar's
codes and β) is evaluated coarse to fine in the cube around the subject's canonical FLAME
(largest extent × ``margin``) and meshed by marching cubes; the head component and its parts (the
eyes) are kept (`pipeline.build.avatar.extract_canonical` over `pipeline.geometry.extract`). T's
colour and N's detail normals are evaluated at the surface's vertices here too, in one network
pass, so the bake only interpolates them and a texture-size change does not query the networks
again. Everything is in the model frame (FLAME ×6, canonical-with-β space).

A field with no surface inside the grid stops the avatar (a deterministic, cached refusal).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from pydantic import Field

from pipeline.runner.stage import Artifact, Stage, StageContext, StageFailed, StageSettings

if TYPE_CHECKING:
    from pipeline.config import Config


def _geometry_default(module: str, name: str) -> Any:
    """A default from `pipeline.geometry` (imported only when settings are made: it pulls in scipy)."""
    import importlib

    return getattr(importlib.import_module(f"pipeline.geometry.{module}"), name)


class ExtractSettings(StageSettings):
    """Settings of `ExtractStage`."""

    resolution: int = Field(256, ge=16, le=1024, description="Final grid resolution per axis (extract.resolution).")
    mise_start: int = Field(32, ge=8, le=256, description="Coarsest MISE resolution (extract.mise_start).")
    margin: float = Field(1.1, gt=1.0, le=2.0, description="Cube side / largest extent of the canonical FLAME.")
    near: float = Field(
        default_factory=lambda: _geometry_default("extract", "DEFAULT_NEAR"),
        ge=0.0,
        description="MISE refinement margin around the level, logit units.",
    )
    dilation: int = Field(1, ge=0, le=4, description="MISE active-cell dilation per level, cells.")
    final_dilation: int = Field(
        0, ge=0, le=4, description="MISE dilation of the last level, cells (the surface is known there)."
    )
    min_part_fraction: float = Field(
        0.005, ge=0.0, le=1.0, description="Extra components (eyes) are kept when their area ≥ this × the head's."
    )


class ExtractStage(Stage):
    """Extract the canonical surface (MISE + marching cubes) and its colour and detail normals from the model."""

    name = "extract"
    version = 3
    Settings = ExtractSettings
    inputs = ("codes",)
    outputs = ("surface",)

    @classmethod
    def settings_from_config(cls, config: Config) -> ExtractSettings:
        return ExtractSettings(resolution=config.extract.resolution, mise_start=config.extract.mise_start)

    def run(self, inputs: Mapping[str, Artifact], settings: ExtractSettings, ctx: StageContext) -> dict[str, dict]:
        import numpy as np

        from pipeline.build.avatar import BuildSettings, extract_canonical, surface_facts
        from pipeline.config import ExtractSettings as ExtractSection
        from pipeline.stages._artifacts import CHUNK, avatar_fields, load_codes, one_torch_thread, save_surface

        codes, extra = load_codes(inputs["codes"], ctx.avatar.id)
        build = BuildSettings(
            extract=ExtractSection(resolution=settings.resolution, mise_start=settings.mise_start),
            margin=settings.margin,
            near=settings.near,
            dilation=settings.dilation,
            final_dilation=settings.final_dilation,
            min_part_fraction=settings.min_part_fraction,
            chunk=CHUNK,
        )
        with one_torch_thread():
            fields = avatar_fields(ctx, codes)
            surface = extract_canonical(fields, build)
            if surface.faces.shape[0] == 0:
                raise StageFailed("the occupancy has no surface inside the extraction grid")
            color, normal = fields.surface(surface.points)
            scan_share = None
            if "scan_points" in extra:  # fit mode, fit.albedo: scan
                from pipeline.build.scan_albedo import ScanSamples, project_scan

                samples = ScanSamples(extra["scan_points"], extra["scan_colors"], extra["scan_normals"])
                trained = ctx.resource("ganhead")
                color, normal, scan_share = project_scan(
                    trained.model,
                    codes.betas,
                    extra["expression"],
                    extra["pose"],
                    surface.points,
                    color,
                    normal,
                    samples,
                )
        grid = surface.grid
        facts = {
            **surface_facts(surface, build),
            "part_names": list(surface.part_names),
            "grid": {"origin": list(grid.origin), "side": grid.side, "resolution": grid.resolution},
            "spacing": grid.spacing,
            "albedo": "model" if scan_share is None else "scan",
        }
        if scan_share is not None:
            facts["scan_albedo_fraction"] = round(scan_share, 4)
        arrays = {
            "points": surface.points.astype(np.float32),
            "faces": surface.faces.astype(np.int32),
            "part_ids": surface.part_ids.astype(np.int32),
            "color": np.asarray(color, np.float32),
            "normal": np.asarray(normal, np.float32),
        }
        save_surface(ctx.output_dir("surface"), arrays, facts)
        return {"surface": facts}
