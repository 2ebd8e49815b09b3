"""USD exporter: an `AvatarAsset` as a UsdSkel + UsdPreviewSurface asset with LOD variants.

Importing this package registers the (no longer applied) ``GanheadAvatarAPI`` schema plugin; do it
before any stage is opened in the process (see `exporters.usd.metadata`).
"""

from __future__ import annotations

from pathlib import Path

from exporters.defaults import BLENDSHAPE_WEIGHTS, UP_AXIS
from exporters.shape_sets import ShapeSets
from exporters.sparse_shapes import DEFAULT_MIN_OFFSET_M

# metadata registers the GanheadAvatarAPI plugin on import, before anything below can open a stage
from exporters.usd import metadata  # noqa: F401
from exporters.usd.stage import build_stage, write_asset
from pipeline.animation.sequence import FlameSequence
from pipeline.asset import AvatarAsset

__all__ = ["build_stage", "export_usd"]


def export_usd(
    asset: AvatarAsset,
    path: str | Path,
    *,
    blendshape_weights: str = BLENDSHAPE_WEIGHTS,
    animation: FlameSequence | None = None,
    fmt: str | None = None,
    up_axis: str = UP_AXIS,
    min_offset: float = DEFAULT_MIN_OFFSET_M,
    shape_sets: ShapeSets | None = None,
    albedo_jpeg_quality: int | None = None,
    normal_map_lods: int | None = None,
    payload: bool = False,
) -> Path:
    """Write ``asset`` as a USD file with its textures in ``<folder>/textures/``.

    Args:
        asset: the avatar: LODs in metres, asset frame (Y up, face +Z), bind pose.
        path: target file; ``.usd``/``.usdc`` (crate, the default deliverable), ``.usda`` (text)
            or ``.usdz`` (package made with ``UsdUtils.CreateNewUsdzPackage``, textures inside).
        blendshape_weights: ``split`` (default: each signed FLAME shape becomes ``_pos``/``_neg``,
            every weight in [0, 1], DCC-safe) or ``signed``.
        animation: a FLAME sequence to write as ``/<AssetId>/Skel/Anim``; split scales are
            chosen so that its weights stay in [0, 1].
        fmt: ``usdc``, ``usda`` or ``usdz``; None picks it from the extension.
        up_axis: ``Y`` (default, the asset frame) or ``Z`` (Omniverse, Isaac Sim): points, normals,
            blendshapes and the skeleton are rotated +90° about X (`exporters.usd.up_axis`).
        min_offset: metres (default 0.05 mm); blendshape offsets shorter than this at file weight 1
            are left out, and the bound is stated as ``ganhead:blendshapeMinOffset``.
        shape_sets: which blendshape sets each LOD carries (`exporters.shape_sets`); None: every set on every LOD.
        albedo_jpeg_quality: deliver the albedo maps as JPEG at this quality (1..100); None: PNG.
        normal_map_lods: only the first this many LODs get their normal map; None: every LOD.
        payload: write ``path`` as a light interface layer (kind, assetInfo, extentsHint) whose root
            carries a payload to ``<stem>_payload.<ext>``, the full asset (`exporters.usd.payload`).

    Returns:
        the written file.
    """
    return write_asset(
        asset,
        Path(path),
        blendshape_weights,
        animation,
        fmt,
        up_axis,
        min_offset,
        shape_sets,
        albedo_jpeg_quality,
        normal_map_lods,
        payload,
    )
