"""Texture images of a scan: read with header-checked sizes (pillow, OpenImageIO fallback) and
packed into one atlas when a mesh has several.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.scans.common import MAX_TEXTURE_PIXELS, ScanError


def read_texture(path: str | Path) -> np.ndarray:
    """Read an image as (H, W, 3) float32 RGB in [0, 1], row 0 at the top (pillow; OpenImageIO fallback).

    Raises:
        ScanError: unreadable or too large.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    try:
        with Image.open(path) as img:  # reads the header only; pixels are decoded by load()
            _check_texture_size(path, img.size[0], img.size[1])
            img.load()
            arr = _pil_to_rgb(img)
    except Image.DecompressionBombError as err:
        why = f"the header declares more than {MAX_TEXTURE_PIXELS} pixels; not decoded"
        raise ScanError(path, "texture", why) from err
    except UnidentifiedImageError as err:
        arr = _read_texture_oiio(path, err)
    except (OSError, ValueError, SyntaxError) as err:
        raise ScanError(path, "texture", f"not a readable image ({type(err).__name__}: {err})") from err
    if arr.shape[0] * arr.shape[1] > MAX_TEXTURE_PIXELS:
        raise ScanError(path, "texture", f"{arr.shape[1]}x{arr.shape[0]} pixels is more than {MAX_TEXTURE_PIXELS}")
    return arr


def _check_texture_size(path: Path, width: int, height: int) -> None:
    """Refuse an image whose header declares more than `MAX_TEXTURE_PIXELS`, before decoding it."""
    if width * height > MAX_TEXTURE_PIXELS:
        raise ScanError(path, "texture", f"{width}x{height} pixels is more than {MAX_TEXTURE_PIXELS}; not decoded")


def _pil_to_rgb(img: Any) -> np.ndarray:
    mode = img.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        raw = np.asarray(img, dtype=np.float64)
        top = 65535.0 if raw.max(initial=0) > 255 or mode.startswith("I;16") else 255.0
        gray = np.clip(raw / top, 0, 1).astype(np.float32)
        return np.repeat(gray[:, :, None], 3, axis=2)
    if mode == "F":
        gray = np.clip(np.asarray(img, dtype=np.float32), 0, 1)
        return np.repeat(gray[:, :, None], 3, axis=2)
    return np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0


def _read_texture_oiio(path: Path, first_err: Exception) -> np.ndarray:
    try:
        import OpenImageIO as oiio
    except ImportError as err:
        raise ScanError(path, "texture", f"not an image pillow can read ({first_err})") from err
    header = oiio.ImageInput.open(str(path))
    if header is None:
        raise ScanError(path, "texture", f"not a readable image ({oiio.geterror() or first_err})")
    try:
        spec = header.spec()
        _check_texture_size(path, spec.width, spec.height * max(spec.depth, 1))
    finally:
        header.close()
    buf = oiio.ImageBuf(str(path))
    if buf.has_error:
        raise ScanError(path, "texture", f"not a readable image ({buf.geterror()})")
    pixels = np.asarray(buf.get_pixels(oiio.FLOAT), dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.shape[2] < 3:
        pixels = np.repeat(pixels[:, :, :1], 3, axis=2)
    return np.clip(pixels[:, :, :3], 0, 1)


@dataclass
class _Tile:
    """One material's colour source while building an atlas: an image or a solid colour."""

    image: np.ndarray | None = None
    color: tuple[float, float, float] | None = None

    def pixels(self) -> np.ndarray:
        if self.image is not None:
            return self.image
        return np.broadcast_to(np.asarray(self.color, np.float32), (2, 2, 3)).copy()


def _build_atlas(
    tiles: list[_Tile], face_tile: np.ndarray, uvs: np.ndarray | None, uv_faces: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pack per-material images/colours into one texture and remap the UVs.

    Args:
        tiles: colour source per material.
        face_tile: (F,) int tile index per face.
        uvs: (T, 2) texture coordinates (bottom-left origin) or None.
        uv_faces: (F, 3) int indices into ``uvs``, −1 where a face has none (allowed on solid tiles).

    Returns:
        texture (H, W, 3) float32, uvs (T', 2) float32, uv_faces (F, 3) int64.
    """
    images = [t.pixels() for t in tiles]
    if len(tiles) == 1 and tiles[0].image is not None and uvs is not None and uv_faces is not None:
        return images[0], uvs.astype(np.float32), uv_faces.astype(np.int64)
    heights = [im.shape[0] for im in images]
    width = max(im.shape[1] for im in images)
    height = sum(heights)
    atlas = np.zeros((height, width, 3), np.float32)
    tops = np.cumsum([0, *heights[:-1]])
    for im, top in zip(images, tops, strict=True):
        atlas[top : top + im.shape[0], : im.shape[1]] = im
    corner_uv = np.full((len(face_tile), 3, 2), 0.5)
    if uvs is not None and uv_faces is not None:
        has = uv_faces >= 0
        corner_uv[has] = uvs[uv_faces[has]]
    solid = np.array([t.image is None for t in tiles])
    corner_uv[solid[face_tile]] = 0.5
    out = np.empty_like(corner_uv)
    for i, im in enumerate(images):
        sel = face_tile == i
        if not sel.any():
            continue
        h, w = im.shape[:2]
        u = np.clip(corner_uv[sel, :, 0], 0.5 / w, 1 - 0.5 / w)
        v = np.clip(corner_uv[sel, :, 1], 0.5 / h, 1 - 0.5 / h)
        out[sel, :, 0] = u * w / width
        out[sel, :, 1] = (height - tops[i] - h + v * h) / height
    flat = out.reshape(-1, 2)
    unique, inverse = np.unique(flat, axis=0, return_inverse=True)
    return atlas, unique.astype(np.float32), inverse.reshape(-1, 3).astype(np.int64)
