"""``extract``: the avatar's canonical surface, MISE + marching cubes of the model's occupancy.

G at D(x, β) (`pipeline.build.fields.ganhead_fields` of the checkpoint's model and the avatar's
codes and β) is evaluated coarse to fine in the cube around the subject's canonical FLAME
(largest extent × ``margin``; a part-aware model: the whole bust, cut flat below the chest) and
meshed by marching cubes; the head component and its parts are kept and composed into skin,
eyeballs, hair and clothing (`extract_canonical` over `pipeline.geometry.extract` and
`pipeline.build.parts`). T's
colour and N's detail normals are evaluated at the surface's vertices here too, in one network
pass, so the bake only interpolates them and a texture-size change does not query the networks
again. Detail normals that stray more than ``detail_normal_max_deg`` from the surface's own normals
are turned back toward them (`pipeline.geometry.attributes.limit_deviation`): N is unreliable
where the surface is (under the nose, in the corners of the mouth), and a normal pointing across
the surface renders as a black patch in every DCC. Everything is in the model frame (FLAME ×6, canonical-with-β space).

A field with no surface inside the grid stops the avatar (a deterministic, cached refusal).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import Field, model_validator

from pipeline.geometry.defaults import EXTRACT_MARGIN, MIN_PART_FRACTION, MISE_DILATION, MISE_NEAR
from pipeline.runner.stage import Artifact, ConfigFieldError, Stage, StageContext, StageFailed, StageSettings


class ExtractSettings(StageSettings):
    """Mesh extraction (MISE + marching cubes of the canonical surface)."""

    resolution: int = Field(256, ge=16, le=1024, description="Final grid resolution per axis.")
    mise_start: int = Field(32, ge=8, le=256, description="Coarsest MISE grid resolution per axis.")
    margin: float = Field(
        EXTRACT_MARGIN, gt=1.0, le=2.0, description="Cube side / largest extent of the canonical FLAME."
    )
    near: float = Field(
        MISE_NEAR,
        ge=0.0,
        description="MISE refinement margin around the level, logit units.",
    )
    dilation: int = Field(MISE_DILATION, ge=0, le=4, description="MISE active-cell dilation per level, cells.")
    final_dilation: int = Field(
        0, ge=0, le=4, description="MISE dilation of the last level, cells (the surface is known there)."
    )
    min_part_fraction: float = Field(
        MIN_PART_FRACTION,
        ge=0.0,
        le=1.0,
        description="Extra components (eyes) are kept when their area ≥ this × the head's.",
    )
    detail_normal_max_deg: float = Field(
        25.0,
        gt=0.0,
        lt=90.0,
        description="N's detail normals are kept up to this angle from the surface's normals; beyond it they "
        "turn back toward them, fully at 90° (a normal across the surface shades black).",
    )

    @model_validator(mode="after")
    def _start_below_final(self) -> ExtractSettings:
        if self.mise_start > self.resolution:
            raise ConfigFieldError(
                "mise_start", f"must not exceed extract.resolution (got {self.mise_start} > {self.resolution})"
            )
        return self


def extract_canonical(fields: Any, settings: ExtractSettings, chunk: int) -> Any:
    """MISE + marching cubes of G in the cube around the subject's canonical FLAME, split into parts.

    With a part head the surface comes back as skin, eyeballs, hair and clothing
    (`pipeline.build.parts.compose_parts`).

    Args:
        fields: the avatar's `pipeline.build.fields.AvatarFields` (occupancy, FLAME vertices and eye
            anchors, model frame).
        settings: resolution, MISE start, margin, near, dilation, final_dilation, min_part_fraction.
        chunk: points per network call.

    Returns:
        The `pipeline.geometry.extract.Surface` (model frame); empty arrays when the occupancy has no
        surface in the grid.
    """
    from pipeline.build.parts import bust_extraction, compose_parts
    from pipeline.geometry.extract import extract_surface, grid_around

    occupancy = fields.occupancy
    if fields.parts is None:
        grid = grid_around(fields.flame_vertices, settings.resolution, settings.margin)
    else:  # a part-aware model: the whole bust, cut flat below the neck
        grid, occupancy = bust_extraction(fields, settings.resolution)
    surface = extract_surface(
        occupancy,
        grid,
        start=settings.mise_start,
        near=settings.near,
        dilation=settings.dilation,
        final_dilation=settings.final_dilation,
        min_part_fraction=settings.min_part_fraction,
        anchors=fields.anchors,
        drop_unanchored=bool(fields.anchors),  # blobs in empty space are not parts; eyeballs are
        chunk=chunk,
    )
    return compose_parts(surface, fields)


def surface_facts(surface: Any, settings: ExtractSettings) -> dict[str, Any]:
    """What the asset's ``metadata["build"]`` records of the extraction (no timings)."""
    from pipeline.geometry.extract import refinement_levels

    return {
        "resolution": settings.resolution,
        "mise_start": settings.resolution // 2 ** refinement_levels(settings.resolution, settings.mise_start),
        "evaluations": surface.n_evaluations,
        "dense_evaluations": surface.n_dense,
        "evaluation_ratio": round(surface.evaluation_ratio, 5),
        "surface_faces": int(surface.faces.shape[0]),
        "surface_points": int(surface.points.shape[0]),
        "watertight": surface.watertight,
        "parts": list(surface.part_names),
    }


class ExtractStage(Stage):
    """Extract the canonical surface (MISE + marching cubes) and its colour and detail normals from the model."""

    name = "extract"
    version = 6
    Settings = ExtractSettings
    section = "extract"
    inputs = ("codes",)
    outputs = ("surface",)

    def run(self, inputs: Mapping[str, Artifact], settings: ExtractSettings, ctx: StageContext) -> dict[str, dict]:
        import numpy as np

        from pipeline.build.scan_albedo import ScanSamples
        from pipeline.build.scan_likeness import FittedPose, fitted_likeness
        from pipeline.geometry.attributes import limit_deviation, vertex_normals
        from pipeline.stages._artifacts import CHUNK, avatar_fields, load_codes, one_torch_thread, save_surface

        codes, extra = load_codes(inputs["codes"], ctx.avatar.id)
        with one_torch_thread():
            fields = avatar_fields(ctx, codes)
            surface = extract_canonical(fields, settings, CHUNK)
            if surface.faces.shape[0] == 0:
                raise StageFailed("the occupancy has no surface inside the extraction grid")
            samples, pose = None, None
            if "scan_points" in extra:  # fit mode with fit.surface or fit.albedo: scan
                samples = ScanSamples(extra["scan_points"], extra["scan_colors"], extra["scan_normals"])
                pose = FittedPose(codes.betas, extra["expression"], extra["pose"])
            info = codes.info or {}
            likeness = fitted_likeness(
                ctx.resource("ganhead").model if samples is not None else None,
                pose,
                surface,
                fields,
                samples,
                wrap=info.get("surface") == "scan",
                albedo=info.get("albedo") == "scan",
            )
        surface, color, normal = likeness.surface, likeness.color, likeness.normal
        normal = limit_deviation(normal, vertex_normals(surface.points, surface.faces), settings.detail_normal_max_deg)
        grid = surface.grid
        facts = {
            **surface_facts(surface, settings),
            "part_names": list(surface.part_names),
            "grid": {"origin": list(grid.origin), "side": grid.side, "resolution": grid.resolution},
            "spacing": grid.spacing,
            **likeness.facts,
        }
        arrays = {
            "points": surface.points.astype(np.float32),
            "faces": surface.faces.astype(np.int32),
            "part_ids": surface.part_ids.astype(np.int32),
            "color": np.asarray(color, np.float32),
            "normal": np.asarray(normal, np.float32),
        }
        save_surface(ctx.output_dir("surface"), arrays, facts)
        return {"surface": facts}
