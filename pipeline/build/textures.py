"""Writing baked maps with OpenImageIO (`exporters.textures.write_image`), atomically."""

from __future__ import annotations

from pathlib import Path

from exporters.textures import write_image
from pipeline.errors import UserError
from pipeline.geometry.bake import BakedMaps

FORMATS: dict[str, tuple[str, int]] = {"png8": (".png", 8), "png16": (".png", 16), "exr": (".exr", 8)}


def write_maps(maps: BakedMaps, folder: str | Path, name: str, fmt: str = "png8") -> dict[str, Path]:
    """Write a LOD's albedo and normal map as ``<folder>/<name>_albedo.<ext>`` and ``_normal.<ext>``.

    Args:
        maps: the baked images ((S, S, 3) float in [0, 1], row 0 at the top).
        folder: output folder (created).
        name: file stem prefix, e.g. ``lod0``.
        fmt: ``png8`` (default, what USD/usdz/glTF deliverables use), ``png16`` or ``exr`` (half
            float; the normal map keeps the [0, 1] encoding, i.e. scale 2 / bias −1 like the PNGs).

    Returns:
        texture role (``albedo``, ``normal``) → written file.
    """
    if fmt not in FORMATS:
        raise UserError(f"texture format: expected one of {', '.join(FORMATS)}, got {fmt!r}")
    suffix, bits = FORMATS[fmt]
    folder = Path(folder)
    return {
        "albedo": write_image(maps.albedo, folder / f"{name}_albedo{suffix}", bit_depth=bits),
        "normal": write_image(maps.normal, folder / f"{name}_normal{suffix}", bit_depth=bits, color_space="raw"),
    }
