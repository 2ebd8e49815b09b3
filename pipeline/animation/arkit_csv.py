"""ARKit-52 weight CSVs, as recorded by face-capture apps, → `FlameSequence` through `RigMaps`.

Expected layout (Epic's Live Link Face writes exactly this): a header row, then one row per
frame. Columns, matched case-insensitively:

- the ARKit blendshape names (``EyeBlinkLeft`` … ``TongueOut``; any subset), weights in [0, 1];
- optional ``Timecode`` (``HH:MM:SS:FF[.sub]``, used to infer the frame rate), ``BlendShapeCount``,
  ``Frame``/``Time``/``Timestamp`` (ignored);
- optional ``HeadYaw``, ``HeadPitch``, ``HeadRoll`` (radians; applied to the neck joint as
  intrinsic Y-X-Z Euler angles: yaw turns the face towards the subject's left, pitch about +X,
  roll about +Z);
- optional ``LeftEyeYaw`` … ``RightEyeRoll`` (ignored: the ``eyeLook*`` units already drive the
  eye joints through ``RigMaps.arkit_to_pose``).

Any other column is an error naming it. ψ = W · arkit_to_expression and θ = W · arkit_to_pose
(+ head rotation on the neck), W being the (T, 52) weights.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.animation.sequence import N_EXPRESSION, FlameSequence
from pipeline.asset import RigMaps
from pipeline.asset_names import ARKIT_NAMES
from pipeline.errors import UserError

LIVE_LINK_FPS = 60.0
STANDARD_RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0, 120.0)
WEIGHT_TOLERANCE = 1e-3
_IGNORED = {"timecode", "blendshapecount", "frame", "time", "timestamp"}
_EYE_ANGLES = {f"{side}eye{axis}" for side in ("left", "right") for axis in ("yaw", "pitch", "roll")}
_HEAD = ("headyaw", "headpitch", "headroll")
_TIMECODE = re.compile(r"^(\d+):(\d{2}):(\d{2})[:;.](\d+)(?:\.(\d+))?$")


@dataclass(frozen=True)
class ArkitTrack:
    """ARKit weights read from a CSV.

    Attributes:
        weights: (T, 52) float64 in [0, 1], columns in ``ARKIT_NAMES`` order (0 where absent).
        head: (T, 3) float64 yaw, pitch, roll in radians, or None when the file has none.
        fps: the frame rate inferred from the timecodes, or None.
    """

    weights: np.ndarray
    head: np.ndarray | None
    fps: float | None


def _infer_fps(timecodes: list[str]) -> float | None:
    parsed = [_TIMECODE.match(tc.strip()) for tc in timecodes]
    if not parsed or not all(parsed):
        return None
    seconds = [int(m.group(1)) * 3600 + int(m.group(2)) * 60 + int(m.group(3)) for m in parsed if m]
    frames = [int(m.group(4)) for m in parsed if m]
    if max(seconds) - min(seconds) < 2:  # need a full second to see the frame counter wrap
        return None
    top = max(frames) + 1
    return min(STANDARD_RATES, key=lambda r: abs(r - top))


def _number(path: Path, header: list[str], row: list[str], r: int, c: int) -> float:
    where = f"{path}: row {r + 2}, column {header[c]!r}"
    try:
        value = float(row[c])
    except ValueError:
        raise UserError(f"{where}: expected a number, got {row[c]!r}") from None
    if not np.isfinite(value):
        raise UserError(f"{where}: expected a finite number, got {row[c]!r}")
    return value


def read_arkit_csv(path: str | Path) -> ArkitTrack:
    """Parse an ARKit weight CSV (see the module docstring).

    Args:
        path: the CSV file.

    Returns:
        the weights, optional head rotation and inferred frame rate.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: CSV file not found")
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise UserError(f"{path}: not a readable CSV file ({err})") from None
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if len(rows) < 2:
        raise UserError(f"{path}: expected a header row and at least one frame row")
    header = [h.strip() for h in rows[0]]
    lookup = {name.lower(): i for i, name in enumerate(ARKIT_NAMES)}
    columns: dict[int, int] = {}
    head_cols: dict[int, int] = {}
    timecode_col: int | None = None
    seen: set[str] = set()
    for c, name in enumerate(header):
        key = name.lower()
        if key in seen:
            raise UserError(f"{path}: column {c + 1} {name!r}: duplicate column")
        seen.add(key)
        if key in lookup:
            columns[c] = lookup[key]
        elif key in _HEAD:
            head_cols[c] = _HEAD.index(key)
        elif key == "timecode":
            timecode_col = c
        elif key in _IGNORED or key in _EYE_ANGLES:
            continue
        else:
            raise UserError(
                f"{path}: column {c + 1} {name!r}: not an ARKit-52 blendshape name nor a known capture column "
                "(Timecode, BlendShapeCount, HeadYaw/HeadPitch/HeadRoll, Left/RightEyeYaw/Pitch/Roll)"
            )
    if not columns:
        raise UserError(f"{path}: header: expected ARKit blendshape columns (e.g. JawOpen, EyeBlinkLeft), found none")

    n = len(rows) - 1
    weights = np.zeros((n, len(ARKIT_NAMES)))
    head = np.zeros((n, 3)) if head_cols else None
    timecodes: list[str] = []
    for r, row in enumerate(rows[1:]):
        if len(row) < len(header):
            raise UserError(f"{path}: row {r + 2}: expected {len(header)} cells, got {len(row)}")

        for c, k in columns.items():
            value = _number(path, header, row, r, c)
            if value < -WEIGHT_TOLERANCE or value > 1.0 + WEIGHT_TOLERANCE:
                raise UserError(f"{path}: row {r + 2}, column {header[c]!r}: expected a weight in [0, 1], got {value}")
            weights[r, k] = min(max(value, 0.0), 1.0)
        if head is not None:
            for c, k in head_cols.items():
                head[r, k] = _number(path, header, row, r, c)
        if timecode_col is not None:
            timecodes.append(row[timecode_col])
    return ArkitTrack(weights, head, _infer_fps(timecodes) if timecodes else None)


def arkit_weights_to_flame(
    weights: np.ndarray, rig_maps: RigMaps, fps: float, head: np.ndarray | None = None
) -> FlameSequence:
    """Map ARKit weights (and an optional head rotation) to FLAME θ and ψ.

    Args:
        weights: (T, N) float ARKit weights in ``rig_maps.arkit_names`` order.
        rig_maps: the asset's ARKit → (ψ, θ) maps.
        fps: frame rate of the weights.
        head: (T, 3) float yaw, pitch, roll in radians for the neck joint, or None.

    Returns:
        the FLAME sequence (θ (T, 15), ψ (T, 50)).
    """
    w = np.asarray(weights, dtype=np.float64)
    to_expr = np.asarray(rig_maps.arkit_to_expression, dtype=np.float64)
    to_pose = np.asarray(rig_maps.arkit_to_pose, dtype=np.float64)
    expr = np.zeros((w.shape[0], N_EXPRESSION))
    k = min(N_EXPRESSION, to_expr.shape[1])
    expr[:, :k] = (w @ to_expr)[:, :k]
    pose = w @ to_pose
    if head is not None:
        neck = Rotation.from_euler("YXZ", np.asarray(head, dtype=np.float64)).as_rotvec()
        pose[:, 3:6] += neck
    return FlameSequence(pose, expr, fps)


def _reorder(track: ArkitTrack, rig_maps: RigMaps, path: Path) -> np.ndarray:
    if tuple(rig_maps.arkit_names) == ARKIT_NAMES:
        return track.weights
    index = {name: i for i, name in enumerate(ARKIT_NAMES)}
    missing = [n for n in rig_maps.arkit_names if n not in index]
    if missing:
        raise UserError(f"{path}: the asset's rig maps name units this reader does not know: {missing[:3]}")
    return track.weights[:, [index[n] for n in rig_maps.arkit_names]]


def load_arkit_csv(path: str | Path, rig_maps: RigMaps, fps: float | None = None) -> FlameSequence:
    """Read an ARKit CSV and map it to a FLAME sequence.

    Args:
        path: the CSV file.
        rig_maps: the asset's ARKit → (ψ, θ) maps.
        fps: the recording rate when the file has no usable timecodes (default 60, Live Link
            Face's rate); ignored when the timecodes give one.

    Returns:
        the FLAME sequence at the recording rate.
    """
    path = Path(path)
    track = read_arkit_csv(path)
    rate = track.fps or fps or LIVE_LINK_FPS
    return arkit_weights_to_flame(_reorder(track, rig_maps, path), rig_maps, rate, track.head)
