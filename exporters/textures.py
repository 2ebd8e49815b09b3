"""Copy and convert texture maps with OpenImageIO, written atomically.

The default deliverable is an 8-bit PNG (what usdz, ARKit and glTF consumers read); 16-bit PNG
and EXR are available for plain USD. Pixels are copied as stored (no colour conversion). The file
says what its pixels are: colour maps carry PNG's sRGB chunk, data maps (normal maps) are written
as raw data with no sRGB, gAMA or cHRM chunk, so no tool treats them as colour; the material
declares the same (USD ``sourceColorSpace``). The albedo may be delivered as a baseline JPEG
(`texture_suffix`; ``export.albedo_jpeg_quality``): a colour photograph-like map that JPEG stores in
a third of the PNG's bytes; data maps stay lossless PNG.

The USD and glTF exporters both ask for the same maps (flat or not, the albedo as JPEG): each
answer is remembered by the sha256 of the source file's bytes, so a map is decoded and encoded
once per process however many LODs, formats or avatars use it.
"""

from __future__ import annotations

import hashlib
import shutil
from collections import OrderedDict
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from pipeline.atomic import atomic_path, atomic_write_bytes
from pipeline.errors import UserError

_FORMATS = {8: oiio.UINT8, 16: oiio.UINT16}
_PNG_FILTER_UP = 32  # libpng's PNG_FILTER_UP
PNG_ZLIB_LEVEL = 5  # zlib's default (6) takes twice as long on a 2048² map for 2-3 % fewer bytes
COLOR_SPACES = ("sRGB", "raw")
_OIIO_COLOR_SPACE = {"sRGB": "sRGB", "raw": "Raw"}  # "Raw": OpenImageIO writes no colour chunks
FLAT_TOLERANCE = 1.0 / 255.0  # a normal map whose pixels all lie this close to one value is flat
JPEG_SUFFIXES = (".jpg", ".jpeg")
DEFAULT_JPEG_QUALITY = 90
_MEMO_ENTRIES = 16  # maps remembered (an avatar's LODs); a JPEG entry holds its encoded bytes

_flat_memo: OrderedDict[str, bool] = OrderedDict()  # sha256 of a normal map's bytes → flat
_jpeg_memo: OrderedDict[tuple[str, str, int], bytes] = OrderedDict()  # (source sha256, colour space, quality)


def _remember(memo: OrderedDict, key: object, value: object) -> None:
    memo[key] = value
    memo.move_to_end(key)
    while len(memo) > _MEMO_ENTRIES:
        memo.popitem(last=False)


def texture_suffix(role: str, albedo_jpeg_quality: int | None = None) -> str:
    """The delivered file suffix of a map: ``.jpg`` for the albedo when a JPEG quality is given, else ``.png``."""
    return ".jpg" if role == "albedo" and albedo_jpeg_quality else ".png"


def texture_file_name(asset_id: str, lod: str, role: str, suffix: str = ".png") -> str:
    """``<asset_id>_<lod>_<role>.png``: unique across a crowd flattened into one folder."""
    return f"{asset_id}_{lod}_{role}{suffix}"


def is_flat_normal_map(path: Path) -> bool:
    """True when every pixel of the map is the same normal (within `FLAT_TOLERANCE`): it adds nothing.

    Integer files are compared in their own codes (8-bit: within one step), floating-point ones as stored.
    """
    key = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    if key not in _flat_memo:
        pixels, top = _read_native(Path(path))
        rgb = pixels[..., :3].reshape(-1, min(pixels.shape[-1], 3))
        tolerance = FLAT_TOLERANCE if top is None else np.round(FLAT_TOLERANCE * top)
        # a baked map shows its spread in a sparse subset already; only a flat-looking one is read whole
        flat = all(_spread(part) <= tolerance for part in (rgb[::4099], rgb))
        _remember(_flat_memo, key, flat)
    return _flat_memo[key]


def _spread(values: np.ndarray) -> float:
    """The largest per-channel range of (N, C) values."""
    return float(np.max(values.max(axis=0).astype(np.float64) - values.min(axis=0))) if len(values) else 0.0


def _read_native(path: Path) -> tuple[np.ndarray, float | None]:
    """Pixels in the file's own integer type with its largest code (8/16-bit), else float32 and None."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise UserError(f"{path}: cannot read texture ({oiio.geterror() or 'unknown image format'})")
    try:
        stored = inp.spec().format
        fmt, top = oiio.FLOAT, None
        for kind, code_max in ((oiio.UINT8, 255.0), (oiio.UINT16, 65535.0)):
            if stored == oiio.TypeDesc(kind):  # TypeDesc compares equal but does not hash alike
                fmt, top = kind, code_max
        pixels = inp.read_image(fmt)
    finally:
        inp.close()
    if pixels is None:
        raise UserError(f"{path}: cannot read texture pixels ({oiio.geterror()})")
    pixels = np.asarray(pixels)
    return (pixels[..., None] if pixels.ndim == 2 else pixels), top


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


def write_image(
    pixels: np.ndarray,
    dst: Path,
    bit_depth: int = 8,
    color_space: str = "sRGB",
    jpeg_quality: int = DEFAULT_JPEG_QUALITY,
) -> Path:
    """Write pixels atomically (temporary name in the same folder, then rename).

    Args:
        pixels: (H, W, C) float in [0, 1] (clipped for integer files), or uint8 codes for an
            8-bit file (written as they are), row 0 at the top.
        dst: target file; the extension picks the format (``.png``, ``.jpg``, ``.exr``, ``.tif`` …).
        bit_depth: 8 or 16 for integer formats; ignored for ``.exr`` (half float) and ``.jpg`` (8).
        color_space: ``sRGB`` (colour) or ``raw`` (data such as normal maps: no colour chunks).
        jpeg_quality: 1..100 for ``.jpg`` (RGB only: an alpha channel is dropped).

    Returns:
        ``dst``.
    """
    dst = Path(dst)
    if color_space not in COLOR_SPACES:
        raise UserError(f"{dst}: color_space: expected one of {COLOR_SPACES}, got {color_space!r}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    jpeg = dst.suffix.lower() in JPEG_SUFFIXES
    bit_depth = 8 if jpeg else bit_depth
    codes = isinstance(pixels, np.ndarray) and pixels.dtype == np.uint8
    if codes and (bit_depth != 8 or dst.suffix.lower() == ".exr"):
        pixels, codes = pixels.astype(np.float32) / 255.0, False
    data = pixels if codes else np.asarray(pixels, dtype=np.float32)
    if data.ndim == 2:
        data = data[..., None]
    if jpeg:
        data = data[..., :3]
    height, width, channels = data.shape
    if codes:  # 8-bit codes, written as they are
        fmt, buf = oiio.UINT8, np.ascontiguousarray(data)
    elif dst.suffix.lower() == ".exr":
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
        spec.attribute("oiio:ColorSpace", _OIIO_COLOR_SPACE[color_space])
        if dst.suffix.lower() == ".exr":
            spec.attribute("compression", "zip")
        elif dst.suffix.lower() == ".png":  # the "up" filter alone: 25 % faster than adaptive, files no bigger
            spec.attribute("png:filter", _PNG_FILTER_UP)
            spec.attribute("png:compressionLevel", PNG_ZLIB_LEVEL)
        elif jpeg:
            if not 1 <= int(jpeg_quality) <= 100:
                raise UserError(f"{dst}: jpeg_quality: expected 1..100, got {jpeg_quality}")
            spec.attribute("Compression", f"jpeg:{int(jpeg_quality)}")
        if not out.open(str(tmp), spec) or not out.write_image(buf):
            err = out.geterror()
            out.close()
            raise OSError(f"{dst}: writing failed: {err}")
        out.close()
    return dst


def _stored_as(src: Path, dst: Path, bit_depth: int, color_space: str = "sRGB") -> bool:
    """True when ``src`` already is what `write_image` would make of it as ``dst`` (format, depth, colour chunks)."""
    if src.suffix.lower() != dst.suffix.lower():
        return False
    if src.suffix.lower() == ".png" and _has_srgb_chunk(src) != (color_space == "sRGB"):
        return False  # a normal map baked as colour is written again as raw data
    inp = oiio.ImageInput.open(str(src))
    if inp is None:
        return False
    try:
        stored = inp.spec().format
    finally:
        inp.close()
    want = oiio.HALF if dst.suffix.lower() == ".exr" else _FORMATS.get(bit_depth)
    return want is not None and stored == oiio.TypeDesc(want)


def copy_texture(src: Path, dst: Path, bit_depth: int = 8, color_space: str = "sRGB") -> Path:
    """Write ``src`` as ``dst`` (default 8-bit PNG): the file's bytes when it already is in that
    format, bit depth and colour space, else read with OpenImageIO and written again.

    Args:
        src: the source texture file.
        dst: target file; its extension picks the format.
        bit_depth: 8 or 16 for integer formats.
        color_space: ``sRGB`` or ``raw`` (see `write_image`).

    Returns:
        ``dst``.
    """
    src = Path(src)
    if not src.is_file():
        raise UserError(f"{src}: texture file not found")
    dst = Path(dst)
    if _stored_as(src, dst, bit_depth, color_space):  # same pixels either way; re-encoding a 2048² PNG costs a second
        dst.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(dst, suffix=dst.suffix) as tmp:
            shutil.copyfile(src, tmp)
        return dst
    return write_image(read_image(src), dst, bit_depth, color_space)


def _has_srgb_chunk(path: Path) -> bool:
    head = Path(path).read_bytes()[:256]
    return head.startswith(b"\x89PNG") and b"sRGB" in head


def write_texture_once(
    src: Path, dst: Path, color_space: str = "sRGB", jpeg_quality: int = DEFAULT_JPEG_QUALITY
) -> Path:
    """`copy_texture` as an 8-bit PNG (or a JPEG for a ``.jpg`` ``dst``), unless ``dst`` already
    holds exactly these pixels in this colour space.

    The USD and glTF exporters both reference ``textures/<id>_<lod>_<role>.png``; whichever runs
    second finds the file written and keeps it, so a delivery stores each map once. A JPEG is
    encoded once per source and settings (its bytes are remembered, `_jpeg_memo`) and written
    wherever it is asked for.
    """
    src, dst = Path(src), Path(dst)
    if dst.suffix.lower() in JPEG_SUFFIXES:
        if not src.is_file():
            raise UserError(f"{src}: texture file not found")
        key = (hashlib.sha256(src.read_bytes()).hexdigest(), color_space, int(jpeg_quality))
        if key not in _jpeg_memo:
            pixels, top = _read_native(src)
            pixels = pixels if top == 255.0 else read_image(src)  # 8-bit codes go to the encoder as they are
            write_image(pixels, dst, 8, color_space, jpeg_quality)
            _remember(_jpeg_memo, key, dst.read_bytes())
            return dst
        data = _jpeg_memo[key]
        _remember(_jpeg_memo, key, data)
        if not (dst.is_file() and dst.read_bytes() == data):
            dst.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(dst, data)
        return dst
    if dst.is_file() and dst.suffix.lower() == ".png" and _has_srgb_chunk(dst) == (color_space == "sRGB"):
        if dst.read_bytes() == src.read_bytes():
            return dst
        want = np.round(np.clip(read_image(src), 0.0, 1.0) * 255.0)
        have = np.round(read_image(dst) * 255.0)
        if want.shape == have.shape and np.array_equal(want, have):
            return dst
    return copy_texture(src, dst, color_space=color_space)
