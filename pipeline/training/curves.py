"""Loss curves of a training run: a CSV of every logged step and a PNG drawn with Pillow.

The CSV has one row per optimiser step (``step`` = steps taken after it) and one column per
loss term or metric; a term that a step did not compute (the first-epoch bone losses later on) is
empty. The PNG has one panel per column, log-scaled where every value is positive.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline.atomic import atomic_path

LEAD = ("step", "loss")
NOT_PLOTTED = ("step", "seconds", "lr", "lbs_points")


def columns_of(rows: Sequence[dict[str, float]]) -> list[str]:
    """``step``, ``loss``, then every other key in first-seen order."""
    seen: list[str] = list(LEAD)
    for row in rows:
        for key in row:
            if key not in seen:
                seen.append(key)
    return seen


def write_csv(path: str | Path, rows: Sequence[dict[str, float]]) -> Path:
    """Write ``rows`` atomically; missing values are empty cells."""
    path = Path(path)
    cols = columns_of(rows)
    with atomic_path(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=cols, restval="")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (int(v) if k == "step" else f"{v:.8g}") for k, v in row.items()})
    return path


def read_csv(path: str | Path) -> list[dict[str, float]]:
    """Rows of a CSV written by `write_csv` (empty cells dropped); [] when the file is missing."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    with path.open(newline="", encoding="utf-8") as fh:
        for raw in csv.DictReader(fh):
            row: dict[str, float] = {}
            for k, v in raw.items():
                if k is None or v in (None, ""):
                    continue
                try:
                    row[k] = float(v)
                except ValueError:
                    continue
            if "step" in row:
                row["step"] = int(row["step"])
                rows.append(row)
    return rows


def _nice(value: float) -> str:
    if value == 0 or 1e-3 <= abs(value) < 1e4:
        return f"{value:.4g}"
    return f"{value:.2e}"


def plot_curves(path: str | Path, rows: Sequence[dict[str, float]], title: str = "", columns: int = 3) -> Path:
    """Draw one panel per logged quantity against the step, as a PNG (atomically).

    Args:
        path: destination ``.png``.
        rows: logged rows (``step`` plus values).
        title: heading of the figure.
        columns: panels per row.

    Returns:
        The path written.
    """
    from PIL import Image, ImageDraw, ImageFont

    path = Path(path)
    keys = [k for k in columns_of(rows) if k not in NOT_PLOTTED]
    panel_w, panel_h, top = 420, 240, 34 if title else 8
    n_rows = max(1, math.ceil(len(keys) / columns))
    image = Image.new("RGB", (panel_w * columns, top + panel_h * n_rows), "white")
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default()
    if title:
        draw.text((10, 10), title, fill="black", font=font)
    for i, key in enumerate(keys):
        x0 = (i % columns) * panel_w
        y0 = top + (i // columns) * panel_h
        pts = [(float(r["step"]), float(r[key])) for r in rows if key in r and math.isfinite(float(r[key]))]
        _panel(draw, font, (x0, y0, panel_w, panel_h), key, pts)
    with atomic_path(path, suffix=".png") as tmp:
        image.save(tmp, format="PNG")
    return path


def _panel(draw: Any, font: Any, box: tuple[int, int, int, int], name: str, pts: list[tuple[float, float]]) -> None:
    """One panel: ``pts`` (step, value) in ``box`` (x, y, width, height) of the image, log-y when all positive."""
    x0, y0, w, h = box
    left, right, upper, lower = x0 + 64, x0 + w - 14, y0 + 22, y0 + h - 26
    draw.rectangle((left, upper, right, lower), outline=(160, 160, 160))
    if not pts:
        draw.text((x0 + 8, y0 + 4), f"{name}: no data", fill="black", font=font)
        return
    log = all(v > 0 for _, v in pts)
    ys = [math.log10(v) if log else v for _, v in pts]
    xs = [s for s, _ in pts]
    x_lo, x_hi = min(xs), max(xs)
    y_lo, y_hi = min(ys), max(ys)
    if x_hi == x_lo:
        x_hi = x_lo + 1
    if y_hi == y_lo:
        y_lo, y_hi = y_lo - 0.5, y_hi + 0.5
    label = f"{name}{' (log)' if log else ''}   last {_nice(pts[-1][1])}"
    draw.text((x0 + 8, y0 + 4), label, fill="black", font=font)

    def to_px(x: float, y: float) -> tuple[float, float]:
        px = left + (x - x_lo) / (x_hi - x_lo) * (right - left)
        py = lower - (y - y_lo) / (y_hi - y_lo) * (lower - upper)
        return px, py

    for frac in (0.0, 0.5, 1.0):
        yv = y_lo + frac * (y_hi - y_lo)
        _, py = to_px(x_lo, yv)
        draw.line((left - 3, py, left, py), fill=(120, 120, 120))
        draw.text((x0 + 4, py - 6), _nice(10**yv if log else yv), fill=(60, 60, 60), font=font)
    draw.text((left, lower + 6), f"{int(x_lo)}", fill=(60, 60, 60), font=font)
    draw.text((right - 40, lower + 6), f"{int(x_hi)}", fill=(60, 60, 60), font=font)
    coords = [to_px(x, y) for x, y in zip(xs, ys, strict=True)]
    if len(coords) == 1:
        cx, cy = coords[0]
        draw.ellipse((cx - 2, cy - 2, cx + 2, cy + 2), fill=(30, 90, 200))
    else:
        draw.line(coords, fill=(30, 90, 200), width=1)
    if len(coords) >= 20:  # a moving average makes noisy curves readable
        k = max(2, len(coords) // 25)
        smooth = [
            to_px(xs[i], sum(ys[max(0, i - k) : i + k + 1]) / len(ys[max(0, i - k) : i + k + 1]))
            for i in range(len(ys))
        ]
        draw.line(smooth, fill=(220, 60, 40), width=2)
