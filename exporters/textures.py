"""Copy and convert texture maps with OpenImageIO, written atomically.

The default deliverable is an 8-bit PNG (what usdz, ARKit and glTF consumers read); 16-bit PNG
and EXR are available for plain USD. Pixels are copied as stored (no colour conversion): the
colour space is declared by the consumer (USD ``sourceColorSpace``), not by the file.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from pipeline.atomic import atomic_path
from pipeline.errors import UserError

_FORMATS = {8: oiio.UINT8, 16: oiio.UINT16}
_PNG_FILTER_UP = 32  # libpng's PNG_FILTER_UP


def read_image(path: Path) -> np.ndarray:
    """Pixels of an image file.

    Args:
        path: any format OpenImageIO reads.

    Returns:
        (H, W, C) float32 in [0, 1] for integer files (EXR values as stored), row 0 at the top.
    """
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise UserError(f"{path}: cannot read texture ({oiio.geterror() or 'unknown image format'})")
    try:
        pixels = inp.read_image(oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise UserError(f"{path}: cannot read texture pixels ({oiio.geterror()})")
    pixels = np.asarray(pixels, dtype=np.float32)
    return pixels[..., None] if pixels.ndim == 2 else pixels


def write_image(pixels: np.ndarray, dst: Path, bit_depth: int = 8) -> Path:
    """Write pixels atomically (temporary name in the same folder, then rename).

    Args:
        pixels: (H, W, C) float in [0, 1] (clipped for integer files), row 0 at the top.
        dst: target file; the extension picks the format (``.png``, ``.exr``, ``.tif`` …).
        bit_depth: 8 or 16 for integer formats; ignored for ``.exr`` (half float).

    Returns:
        ``dst``.
    """
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    data = np.asarray(pixels, dtype=np.float32)
    if data.ndim == 2:
        data = data[..., None]
    height, width, channels = data.shape
    if dst.suffix.lower() == ".exr":
        fmt, buf = oiio.HALF, data
    else:
        if bit_depth not in _FORMATS:
            raise UserError(f"{dst}: bit_depth: expected 8 or 16, got {bit_depth}")
        fmt = _FORMATS[bit_depth]
        top = 255.0 if bit_depth == 8 else 65535.0
        buf = np.round(np.clip(data, 0.0, 1.0) * top).astype(np.uint8 if bit_depth == 8 else np.uint16)
    with atomic_path(dst, suffix=dst.suffix) as tmp:  # OpenImageIO picks the writer from the suffix
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise UserError(f"{dst}: no image writer for {dst.suffix!r} ({oiio.geterror()})")
        spec = oiio.ImageSpec(width, height, channels, fmt)
        if dst.suffix.lower() == ".exr":
            spec.attribute("compression", "zip")
        elif dst.suffix.lower() == ".png":  # the "up" filter alone: 25 % faster than adaptive, files no bigger
            spec.attribute("png:filter", _PNG_FILTER_UP)
        if not out.open(str(tmp), spec) or not out.write_image(buf):
            err = out.geterror()
            out.close()
            raise OSError(f"{dst}: writing failed: {err}")
        out.close()
    return dst


def _stored_as(src: Path, dst: Path, bit_depth: int) -> bool:
    """True when ``src`` already is what `write_image` would make of it as ``dst`` (format and depth)."""
    if src.suffix.lower() != dst.suffix.lower():
        return False
    inp = oiio.ImageInput.open(str(src))
    if inp is None:
        return False
    try:
        stored = inp.spec().format
    finally:
        inp.close()
    want = oiio.HALF if dst.suffix.lower() == ".exr" else _FORMATS.get(bit_depth)
    return want is not None and stored == oiio.TypeDesc(want)


def copy_texture(src: Path, dst: Path, bit_depth: int = 8) -> Path:
    """Write ``src`` as ``dst`` (default 8-bit PNG): the file's bytes when it already is in that
    format and bit depth, else read with OpenImageIO and written again.

    Args:
        src: the source texture file.
        dst: target file; its extension picks the format.
        bit_depth: 8 or 16 for integer formats.

    Returns:
        ``dst``.
    """
    src = Path(src)
    if not src.is_file():
        raise UserError(f"{src}: texture file not found")
    dst = Path(dst)
    if _stored_as(src, dst, bit_depth):  # same pixels either way; re-encoding a 2048² PNG costs a second
        dst.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(dst, suffix=dst.suffix) as tmp:
            shutil.copyfile(src, tmp)
        return dst
    return write_image(read_image(src), dst, bit_depth)
