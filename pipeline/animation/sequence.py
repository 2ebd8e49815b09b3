"""`FlameSequence`: a FLAME animation (pose θ, expression ψ, frame rate) and its file loaders.

Accepted files:

- ``.npz`` with ``pose`` (T, 15) or (T, 6) (global + jaw, as DECA writes), ``expression`` (T, E)
  and optionally ``fps``; or FLAME-style keys ``global_orient``/``root_pose``/``global_pose``,
  ``neck_pose``, ``jaw_pose``, ``eye_pose`` (T, 6) or ``leye_pose`` + ``reye_pose`` (T, 3 each) and
  ``expression``/``exp``/``expr``. Loaded with ``allow_pickle=False``.
- ``.json``: ``{"fps": 30, "pose": [[15 floats], ...], "expression": [[E floats], ...]}``.

Expressions with more than 50 columns keep the first 50, fewer are zero-padded. Angles are
radians, axis-angle, FLAME joint order (root, neck, jaw, left eye, right eye).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from pipeline.atomic import atomic_path
from pipeline.errors import UserError

N_EXPRESSION = 50
N_POSE = 15
DEFAULT_FPS = 30.0


@dataclass(frozen=True)
class FlameSequence:
    """A FLAME animation.

    Attributes:
        pose: (T, 15) float64 axis-angle θ, radians, 5 joints × 3 (root, neck, jaw, eyes).
        expression: (T, 50) float64 ψ.
        fps: frames per second (> 0).
    """

    pose: np.ndarray
    expression: np.ndarray
    fps: float

    def __post_init__(self) -> None:
        pose = np.asarray(self.pose, dtype=np.float64)
        expr = np.asarray(self.expression, dtype=np.float64)
        if pose.ndim != 2 or pose.shape[1] != N_POSE or pose.shape[0] < 1:
            raise ValueError(f"pose must be (T, 15) with T ≥ 1, got {pose.shape}")
        if expr.shape != (pose.shape[0], N_EXPRESSION):
            raise ValueError(f"expression must be ({pose.shape[0]}, 50), got {expr.shape}")
        if not (np.isfinite(pose).all() and np.isfinite(expr).all()):
            raise ValueError("pose and expression must be finite")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be positive, got {self.fps}")
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "expression", expr)
        object.__setattr__(self, "fps", float(self.fps))

    @property
    def n_frames(self) -> int:
        return int(self.pose.shape[0])

    def theta(self, frame: int) -> np.ndarray:
        """(5, 3) float64 axis-angle pose of one frame."""
        return self.pose[frame].reshape(5, 3)

    def resampled(self, fps: float) -> FlameSequence:
        """The same motion at another frame rate (joint rotations by slerp, ψ linearly).

        Args:
            fps: the new frame rate (> 0).

        Returns:
            a sequence covering the same duration, ``round(duration · fps) + 1`` frames.
        """
        if abs(fps - self.fps) < 1e-9 or self.n_frames == 1:
            return FlameSequence(self.pose, self.expression, fps)
        t_src = np.arange(self.n_frames) / self.fps
        n_out = int(round(t_src[-1] * fps)) + 1
        t_out = np.minimum(np.arange(n_out) / fps, t_src[-1])
        pose = np.empty((n_out, N_POSE))
        for j in range(5):
            rots = Rotation.from_rotvec(self.pose[:, 3 * j : 3 * j + 3])
            pose[:, 3 * j : 3 * j + 3] = Slerp(t_src, rots)(t_out).as_rotvec()
        expr = np.stack([np.interp(t_out, t_src, self.expression[:, k]) for k in range(N_EXPRESSION)], axis=1)
        return FlameSequence(pose, expr, fps)


def _fit_expression(expr: np.ndarray, where: str) -> np.ndarray:
    if expr.ndim != 2:
        raise UserError(f"{where}: expected a (T, E) array of expression coefficients, got shape {expr.shape}")
    out = np.zeros((expr.shape[0], N_EXPRESSION))
    k = min(N_EXPRESSION, expr.shape[1])
    out[:, :k] = expr[:, :k]
    return out


def _pose_from_parts(parts: dict[str, np.ndarray], path: Path) -> np.ndarray:
    def get(names: tuple[str, ...], width: int) -> np.ndarray | None:
        for name in names:
            if name in parts:
                arr = np.asarray(parts[name], dtype=np.float64)
                if arr.ndim != 2 or arr.shape[1] != width:
                    raise UserError(f"{path}: field {name!r}: expected (T, {width}), got shape {arr.shape}")
                return arr
        return None

    root = get(("global_orient", "root_pose", "global_pose"), 3)
    neck = get(("neck_pose",), 3)
    jaw = get(("jaw_pose",), 3)
    eyes = get(("eye_pose",), 6)
    if eyes is None:
        left, right = get(("leye_pose",), 3), get(("reye_pose",), 3)
        if left is not None or right is not None:
            ref = left if left is not None else right
            eyes = np.concatenate(
                [left if left is not None else np.zeros_like(ref), right if right is not None else np.zeros_like(ref)],
                axis=1,
            )
    present = [a for a in (root, neck, jaw, eyes) if a is not None]
    if not present:
        raise UserError(
            f"{path}: no pose: expected field 'pose' (T, 15) or FLAME-style "
            "'global_orient'/'jaw_pose'/'neck_pose'/'eye_pose'"
        )
    n = present[0].shape[0]
    if any(a.shape[0] != n for a in present):
        raise UserError(f"{path}: pose fields have different frame counts: {[a.shape[0] for a in present]}")
    zero3 = np.zeros((n, 3))
    return np.concatenate(
        [
            root if root is not None else zero3,
            neck if neck is not None else zero3,
            jaw if jaw is not None else zero3,
            eyes if eyes is not None else np.zeros((n, 6)),
        ],
        axis=1,
    )


def _from_fields(fields: dict[str, object], path: Path) -> FlameSequence:
    numeric: dict[str, np.ndarray] = {}
    for key, value in fields.items():
        try:
            numeric[key] = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise UserError(f"{path}: field {key!r}: expected numbers") from None
    if "pose" in numeric:
        pose = numeric["pose"]
        if pose.ndim == 1 and pose.shape[0] in (6, N_POSE):
            pose = pose[None]
        if pose.ndim != 2 or pose.shape[1] not in (6, N_POSE):
            raise UserError(f"{path}: field 'pose': expected (T, 15) or (T, 6) axis-angle radians, got {pose.shape}")
        if pose.shape[1] == 6:  # DECA: global + jaw
            pose = np.concatenate([pose[:, :3], np.zeros((len(pose), 3)), pose[:, 3:], np.zeros((len(pose), 6))], 1)
    else:
        pose = _pose_from_parts(numeric, path)
    expr_key = next((k for k in ("expression", "exp", "expr") if k in numeric), None)
    if expr_key is None:
        expr = np.zeros((pose.shape[0], N_EXPRESSION))
    else:
        raw = numeric[expr_key]
        if raw.ndim == 1:
            raw = raw[None]
        expr = _fit_expression(raw, f"{path}: field {expr_key!r}")
    if expr.shape[0] != pose.shape[0]:
        raise UserError(f"{path}: field {expr_key!r}: {expr.shape[0]} frames, but the pose has {pose.shape[0]} frames")
    fps = DEFAULT_FPS
    if "fps" in numeric:
        fps_arr = numeric["fps"].reshape(-1)
        if fps_arr.size != 1 or not np.isfinite(fps_arr[0]) or fps_arr[0] <= 0:
            raise UserError(f"{path}: field 'fps': expected one positive number, got {fields['fps']!r}")
        fps = float(fps_arr[0])
    if pose.shape[0] == 0:
        raise UserError(f"{path}: the sequence has no frames")
    if not (np.isfinite(pose).all() and np.isfinite(expr).all()):
        raise UserError(f"{path}: pose/expression: expected finite numbers (found NaN or Inf)")
    return FlameSequence(pose, expr, fps)


def load_sequence(path: str | Path) -> FlameSequence:
    """Load a FLAME sequence from ``.npz`` or ``.json`` (see the module docstring).

    Args:
        path: the file.

    Returns:
        the sequence; fps defaults to 30 when the file has none.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: sequence file not found")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                fields = {k: data[k] for k in data.files}
        except (OSError, ValueError, zipfile.BadZipFile) as err:
            raise UserError(f"{path}: not a readable .npz of numeric arrays ({err})") from None
    elif suffix == ".json":
        try:
            fields = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise UserError(f"{path}: not valid JSON ({err})") from None
        if not isinstance(fields, dict):
            raise UserError(f"{path}: expected a JSON object with 'pose', 'expression' and 'fps'")
    else:
        raise UserError(f"{path}: unknown sequence format {suffix!r}: expected .npz, .json or .csv (ARKit)")
    return _from_fields(fields, path)


def save_sequence_npz(sequence: FlameSequence, path: str | Path) -> Path:
    """Write ``pose``, ``expression`` and ``fps`` to an ``.npz`` (atomically)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".npz") as tmp:  # with .npz, np.savez adds no extension
        np.savez(tmp, pose=sequence.pose, expression=sequence.expression, fps=np.float64(sequence.fps))
    return path
