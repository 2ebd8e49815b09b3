"""``bake``: albedo and tangent-space normal maps per LOD, baked from the full-resolution surface.

For every LOD and its atlas, texels are projected onto the ``surface`` artifact and T's colour and
N's detail normals (evaluated there by ``extract``) are interpolated (`bake_lod`
over `pipeline.geometry.bake.bake_maps`, a per-face lattice at the extraction grid's spacing, or
every texel where that is fewer points; each projected to its exact closest source point).
The normal map is relative to the asset's own vertex normals, i.e. those of the LOD's *bind
points* (canonical points minus the pose correctives at the canonical pose), which is what the
exporters' MikkTSpace tangents are computed from; the bind points need C's pose bases at the LOD
vertices, so this stage evaluates them (`pipeline.stages._rigging.lod_bind_points`; the ``rig``
stage computes the same points again with the rest of the rig, a cheap network pass).

Maps are written with OpenImageIO as ``maps/<lod>_{albedo,normal}.<ext>`` in ``bake.format``
(png8, png16 or exr). glTF and the previews need PNG, so for ``exr`` 8-bit PNG copies are written
too and the asset uses those; the EXR masters stay in this stage's cached artifact.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import AfterValidator, Field

from pipeline.geometry.defaults import BAKE_PADDING
from pipeline.runner.stage import Artifact, ConfigFieldError, Stage, StageContext, StageSettings

if TYPE_CHECKING:
    import numpy as np

    from pipeline.geometry.bake import BakedMaps, SurfaceLocator
    from pipeline.geometry.lod import LodLevel
    from pipeline.geometry.uv import UvLayout


def _powers_of_two(values: list[int]) -> list[int]:
    for i, n in enumerate(values):
        if n < 16 or n > 8192 or n & (n - 1):
            raise ConfigFieldError(f"[{i}]", f"must be a power of two between 16 and 8192 (got {n})")
    return values


# texture size in pixels per LOD; the checks travel with the type (`shared_field`)
TextureSizes = Annotated[list[int], Field(min_length=1, max_length=8), AfterValidator(_powers_of_two)]


class BakeSettings(StageSettings):
    """Texture baking (the ``unwrap`` and ``head`` stages read its sizes and padding)."""

    texture_sizes: TextureSizes = Field(
        default_factory=lambda: [2048, 1024, 512, 256],
        description="Texture size in pixels per LOD (a power of two), one per lod.faces entry.",
    )
    format: Literal["png8", "png16", "exr"] = Field("png8", description="Texture file format.")
    padding: int = Field(BAKE_PADDING, ge=0, le=64, description="Dilation past chart edges, in pixels.")
    sample_at: Literal["grid", "texels"] = Field(
        "grid",
        description="grid: project a per-face lattice at the extraction grid's spacing (or the texel size, if "
        "coarser) and interpolate; texels: project every texel.",
    )


def bake_lod(
    points: np.ndarray,
    faces: np.ndarray,
    bind: np.ndarray,
    layout: UvLayout,
    locator: SurfaceLocator,
    src_color: np.ndarray,
    src_normal: np.ndarray,
    padding: int,
    spacing: float | None,
    groups: tuple[Any, np.ndarray] | None = None,
) -> tuple[np.ndarray, BakedMaps]:
    """Albedo and tangent-space normal maps of one LOD, relative to its bind points' normals.

    Args:
        points: (V, 3) float LOD vertices, model frame (what texels project from).
        faces: (F, 3) int LOD triangles.
        bind: (V, 3) float32 the LOD's bind points in metres (`pipeline.stages._rigging.lod_bind_points`).
        layout: its atlas (the ``unwrap`` stage's).
        locator: the full-resolution surface (`pipeline.geometry.bake.surface_locator`, model frame).
        src_color: (V_src, 3) colour at the surface's vertices.
        src_normal: (V_src, 3) detail normals there.
        padding: chart dilation, texels (``bake.padding``).
        spacing: bake lattice spacing (model units; the extraction grid's), or None for every texel.
        groups: (`pipeline.geometry.bake.group_locators` of the surface, (F,) group per LOD face), or None.

    Returns:
        (V, 3) float32 the asset's vertex normals (of ``bind``) and the `BakedMaps`.
    """
    from pipeline.geometry.attributes import vertex_normals
    from pipeline.geometry.bake import bake_maps

    normals = vertex_normals(bind, faces)
    maps = bake_maps(
        points,
        faces,
        normals,
        layout.uvs,
        layout.uv_faces,
        layout.size,
        locator,
        src_color,
        src_normal,
        padding=padding,
        tangent_points=bind,
        sample_spacing=spacing,
        groups=groups,
    )
    return normals, maps


def lod_facts(level: LodLevel, layout: UvLayout, maps: BakedMaps) -> dict[str, Any]:
    """What ``metadata["build"]["lods"]`` records of one LOD (no timings)."""
    return {
        "name": level.name,
        "budget": level.budget,
        "faces": level.n_faces,
        "points": level.n_points,
        "watertight": level.watertight,
        "charts": layout.n_charts,
        "texture_size": layout.size,
        "texel_coverage": round(float(maps.covered.mean()), 4),
        "bake_samples": maps.n_samples,
    }


EYE_PARTS = ("left_eye", "right_eye")  # closed parts whose texels read only their own surface


class BakeStage(Stage):
    """Bake albedo and tangent-space normal maps for every LOD from the full-resolution surface."""

    name = "bake"
    version = 4
    Settings = BakeSettings
    section = "bake"
    inputs = ("codes", "surface", "lods", "uvs")
    outputs = ("textures",)

    def run(self, inputs: Mapping[str, Artifact], settings: BakeSettings, ctx: StageContext) -> dict[str, dict]:
        import numpy as np

        from pipeline.build.textures import write_maps
        from pipeline.geometry.bake import group_locators, surface_locator
        from pipeline.runner.stage import StageFailed
        from pipeline.stages._artifacts import (
            CHUNK,
            avatar_fields,
            load_codes,
            load_lods,
            load_surface,
            load_uvs,
            one_torch_thread,
        )
        from pipeline.stages._rigging import lod_bind_points, rigid_joints

        codes, _ = load_codes(inputs["codes"], ctx.avatar.id)
        surface, surface_facts = load_surface(inputs["surface"])
        lods = load_lods(inputs["lods"])
        layouts = load_uvs(inputs["uvs"])
        if len(layouts) != len(lods):
            raise StageFailed(f"{len(lods)} LODs but {len(layouts)} UV atlases")
        locator = surface_locator(surface["points"], surface["faces"])
        names = list(surface_facts.get("part_names") or ["skin"])
        groups = None
        if any(name in EYE_PARTS for name in names):  # eyeballs bake from themselves, the shell from the shell
            group_of = np.array([names.index(n) + 1 if n in EYE_PARTS else 0 for n in names], np.int64)
            by_part = group_locators(locator, group_of[np.asarray(surface["part_ids"], np.int64)])
        spacing = float(surface_facts["spacing"]) if settings.sample_at == "grid" else None
        folder = ctx.output_dir("textures")
        out = []
        with one_torch_thread():
            fields = avatar_fields(ctx, codes)
            binds = [lod_bind_points(fields, level.points, CHUNK, rigid_joints(level)) for level in lods]
        for level, layout, bind in zip(lods, layouts, binds, strict=True):
            if any(name in EYE_PARTS for name in names):
                lod_group = group_of[[names.index(n) for n in level.part_names]][np.asarray(level.part_ids, np.int64)]
                groups = (by_part, lod_group)
            _, maps = bake_lod(
                level.points,
                level.faces,
                bind,
                layout,
                locator,
                surface["color"],
                surface["normal"],
                settings.padding,
                spacing,
                groups,
            )
            files = write_maps(maps, folder / "maps", level.name, settings.format)
            if settings.format == "exr":  # the asset's textures must be PNG (glTF, previews)
                files = write_maps(maps, folder / "png", level.name, "png8")
            out.append(
                {
                    **lod_facts(level, layout, maps),
                    "files": {role: path.relative_to(folder).as_posix() for role, path in sorted(files.items())},
                }
            )
        return {"textures": {"format": settings.format, "lods": out}}
