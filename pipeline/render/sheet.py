"""Contact sheets and atomic PNG writing.

Images here are (H, W, 3) uint8 sRGB with row 0 at the top, as :func:`render_mesh` returns them.
"""

from __future__ import annotations

import functools
import os
import unicodedata
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from pipeline.atomic import atomic_path

#: Sheet background and text colours, sRGB uint8.
SHEET_BACKGROUND = (32, 33, 36)
LABEL_COLOR = (225, 226, 228)
TITLE_COLOR = (245, 245, 246)


def _as_rgb(image: np.ndarray, index: int) -> np.ndarray:
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"images[{index}]: expected dtype uint8, got {arr.dtype}")
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ValueError(f"images[{index}]: expected shape (H, W), (H, W, 3) or (H, W, 4), got {arr.shape}")
    if arr.shape[2] == 4:  # composite over the sheet background
        alpha = arr[:, :, 3:4].astype(np.float32) / 255.0
        bg = np.asarray(SHEET_BACKGROUND, dtype=np.float32)
        arr = np.round(arr[:, :, :3] * alpha + bg * (1.0 - alpha)).astype(np.uint8)
    return arr


@functools.lru_cache(maxsize=16)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's built-in font (the same on every machine, so sheets hash the same)."""
    return ImageFont.load_default(size=size)


@functools.lru_cache(maxsize=4096)
def _has_glyph(size: int, char: str) -> bool:
    """Whether the built-in font draws ``char`` (a missing glyph renders as the .notdef box)."""
    font = _font(size)
    missing = font.getmask("\ue000")  # private use: never in the font
    mask = font.getmask(char)
    return not (mask.size == missing.size and bytes(mask) == bytes(missing))


def _displayable(text: str, size: int) -> str:
    """``text`` with characters the built-in font lacks spelled with ones it has.

    Accents are dropped (``é`` -> ``e``), compatibility forms decomposed (``²`` -> ``2``), Greek
    letters named (``β`` -> ``beta``, ``Ψ`` -> ``Psi``), dashes become ``-``; anything else ``?``.
    """
    out = []
    for char in text:
        if _has_glyph(size, char):
            out.append(char)
            continue
        plain = "".join(c for c in unicodedata.normalize("NFKD", char) if not unicodedata.combining(c))
        name = unicodedata.name(char, "")
        if plain and plain != char and all(_has_glyph(size, c) for c in plain):
            out.append(plain)
        elif name.startswith("GREEK") and "LETTER" in name:
            word = name.split()[-1].lower()
            out.append(word.capitalize() if "CAPITAL" in name else word)
        elif unicodedata.category(char) == "Pd":
            out.append("-")
        elif char == "\u00d7":
            out.append("x")
        else:
            out.append("?")
    return "".join(out)


def _fit_text(draw: ImageDraw.ImageDraw, text: str, font: ImageFont.ImageFont, width: int) -> str:
    """``text`` shortened with an ellipsis so that it fits in ``width`` pixels."""
    if draw.textlength(text, font=font) <= width:
        return text
    lo, hi = 0, len(text)
    while lo < hi:  # longest prefix that fits with the ellipsis
        mid = (lo + hi + 1) // 2
        if draw.textlength(text[:mid] + "…", font=font) <= width:
            lo = mid
        else:
            hi = mid - 1
    return text[:lo] + "…"


def contact_sheet(
    images: Sequence[np.ndarray],
    labels: Sequence[str] | None = None,
    columns: int = 4,
    title: str | None = None,
    *,
    padding: int = 8,
    label_height: int = 20,
    title_height: int = 32,
) -> np.ndarray:
    """Lay images out in a grid with a text label under each tile.

    Every cell is the size of the largest image; smaller images are centred in theirs. The
    layout, with ``rows = ceil(len(images) / columns)`` and ``(tile_h, tile_w)`` the largest
    image size, is exactly::

        width  = columns * tile_w + (columns + 1) * padding
        height = (title_height if title else 0) + rows * (tile_h + label_height) + (rows + 1) * padding

    Args:
        images: N images, each (H, W, 3), (H, W, 4) (alpha composited over the sheet) or (H, W)
            uint8 sRGB, row 0 at the top.
        labels: N strings shown centred under the tiles (shortened with an ellipsis to fit), or
            None for no text (the label strips are still reserved, so the size is the same).
            Drawn with Pillow's built-in font, which covers ASCII and a little more: other
            characters are spelled out (``β`` -> ``beta``, ``é`` -> ``e``, else ``?``).
        columns: tiles per row, >= 1; fewer are used when there are fewer images.
        title: optional line of text across the top.
        padding: gap between tiles and around the border, pixels.
        label_height: height of the strip under each tile for its label, pixels.
        title_height: height of the title strip when ``title`` is given, pixels.

    Returns:
        (height, width, 3) uint8 sRGB image.

    Raises:
        ValueError: no images, mismatched labels, bad shapes or layout numbers.
    """
    if len(images) == 0:
        raise ValueError("contact_sheet: needs at least one image")
    if labels is not None and len(labels) != len(images):
        raise ValueError(f"contact_sheet: {len(labels)} labels for {len(images)} images")
    if int(columns) < 1:
        raise ValueError(f"contact_sheet: columns must be >= 1, got {columns}")
    if padding < 0 or label_height < 0 or title_height < 0:
        raise ValueError("contact_sheet: padding, label_height and title_height must be >= 0")
    tiles = [_as_rgb(img, i) for i, img in enumerate(images)]
    columns = min(int(columns), len(tiles))
    rows = -(-len(tiles) // columns)
    tile_h = max(t.shape[0] for t in tiles)
    tile_w = max(t.shape[1] for t in tiles)
    top = title_height if title else 0
    width = columns * tile_w + (columns + 1) * padding
    height = top + rows * (tile_h + label_height) + (rows + 1) * padding

    sheet = np.empty((height, width, 3), dtype=np.uint8)
    sheet[:] = SHEET_BACKGROUND
    origins = []
    for i, tile in enumerate(tiles):
        r, c = divmod(i, columns)
        x = padding + c * (tile_w + padding)
        y = top + padding + r * (tile_h + label_height + padding)
        oy, ox = (tile_h - tile.shape[0]) // 2, (tile_w - tile.shape[1]) // 2
        sheet[y + oy : y + oy + tile.shape[0], x + ox : x + ox + tile.shape[1]] = tile
        origins.append((x, y + tile_h))

    if not title and (labels is None or label_height < 6):
        return sheet
    canvas = Image.fromarray(sheet)
    draw = ImageDraw.Draw(canvas)
    if labels is not None and label_height >= 6:
        size = max(6, int(label_height * 0.62))
        font = _font(size)
        for (x, y), label in zip(origins, labels, strict=True):
            text = _fit_text(draw, _displayable(str(label), size), font, tile_w)
            draw.text((x + tile_w / 2, y + label_height / 2), text, fill=LABEL_COLOR, font=font, anchor="mm")
    if title:
        size = max(6, int(title_height * 0.55))
        font = _font(size)
        text = _fit_text(draw, _displayable(str(title), size), font, max(1, width - 2 * padding))
        draw.text((padding, top / 2 + padding / 2), text, fill=TITLE_COLOR, font=font, anchor="lm")
    return np.asarray(canvas, dtype=np.uint8).copy()


def save_png(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write an image as PNG atomically (temporary file in the same folder, then ``os.replace``).

    The bytes depend only on the pixels (no timestamps), so equal images give equal hashes.

    Args:
        path: destination file; its folder must exist.
        image: (H, W, 3) RGB, (H, W, 4) RGBA or (H, W) grey, uint8 sRGB, row 0 at the top.

    Returns:
        The destination path.

    Raises:
        ValueError: wrong dtype or shape.
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ValueError(f"save_png: expected dtype uint8, got {arr.dtype}")
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] in (3, 4))) or arr.size == 0:
        raise ValueError(f"save_png: expected shape (H, W), (H, W, 3) or (H, W, 4), got {arr.shape}")
    dest = Path(path)
    with atomic_path(dest) as tmp:
        Image.fromarray(np.ascontiguousarray(arr)).save(tmp, format="PNG")
    return dest
