"""USD exporter: an `AvatarAsset` as a UsdSkel + UsdPreviewSurface asset with LOD variants.

Importing this package registers the ``GanheadAvatarAPI`` schema plugin with usd-core; do it
before any stage is opened in the process (see `exporters.usd.metadata`).
"""

from __future__ import annotations

from pathlib import Path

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
    blendshape_weights: str = "split",
    animation: FlameSequence | None = None,
    fmt: str | None = None,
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

    Returns:
        the written file.
    """
    return write_asset(asset, Path(path), blendshape_weights, animation, fmt)
