"""FLAME-layout parameters of a scan (`FlameParams`): read from ``.npz``, ``.json`` or ``.pkl`` (the
restricted unpickler), checked, and written back as ``.npz``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.atomic import atomic_path
from pipeline.data.scans.common import N_BETAS, N_EXPRESSION, POSE_DIM, ScanError


@dataclass(frozen=True)
class FlameParams:
    """FLAME-layout parameters of one scan (``p_scan ≈ scale · v(β, ψ, θ) + transl``).

    Attributes:
        betas: (100,) float32 identity coefficients β.
        expression: (50,) float32 expression coefficients ψ.
        pose: (15,) float32 axis-angle radians for [root, neck, jaw, left_eye, right_eye].
        scale: scan units per model metre (1 for synthetic scans).
        transl: (3,) float32 translation in scan units.
        source: the file they came from ("" when built in memory).
    """

    betas: np.ndarray
    expression: np.ndarray
    pose: np.ndarray
    scale: float = 1.0
    transl: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    source: str = ""

    def arrays(self) -> dict[str, np.ndarray]:
        """The npz layout of the contract: betas, expression, pose, scale (), transl (3,), float32."""
        return {
            "betas": np.asarray(self.betas, np.float32),
            "expression": np.asarray(self.expression, np.float32),
            "pose": np.asarray(self.pose, np.float32),
            "scale": np.asarray(self.scale, np.float32),
            "transl": np.asarray(self.transl, np.float32),
        }

    def ganhead_vector(self) -> np.ndarray:
        """(169,) float32 GANHead layout [scale=1, transl=0 (3), pose (15), β (100), ψ (50)].

        Scale and translation are 1 and 0 because normalised scans are already in the model frame.
        """
        return np.concatenate([[1.0], np.zeros(3), self.pose, self.betas, self.expression]).astype(np.float32)


def _flat(path: Path, key: str, value: Any) -> np.ndarray:
    if hasattr(value, "to_numpy") and not isinstance(value, np.ndarray):
        value = value.to_numpy()
    try:
        arr = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError) as err:
        raise ScanError(path, key, f"expected numbers, got {type(value).__name__}") from err
    if not np.isfinite(arr).all():
        raise ScanError(path, key, "contains NaN or Inf")
    return arr


def _first(data: Mapping[str, Any], *keys: str) -> tuple[str, Any] | None:
    for key in keys:
        if key in data:
            return key, data[key]
    return None


def flame_params_from_mapping(data: Mapping[str, Any], path: str | Path = "") -> FlameParams:
    """Validate a dict of FLAME parameters (see the module docstring for the keys).

    Raises:
        ScanError: a key is missing, has the wrong length, or holds NaN/Inf.
    """
    path = Path(path)
    found = _first(data, "betas", "shape")
    if found is None:
        raise ScanError(path, "betas", "missing (expected 100 identity coefficients)")
    betas = _flat(path, found[0], found[1])
    exp_found = _first(data, "expression", "exp", "expr")
    if exp_found is not None:
        expression = _flat(path, exp_found[0], exp_found[1])
        betas = betas[:N_BETAS]  # a full FLAME shape (300) is cut to GANHead's first 100
    elif len(betas) == N_BETAS + N_EXPRESSION:
        betas, expression = betas[:N_BETAS], betas[N_BETAS:]
    elif len(betas) <= N_BETAS:
        expression = np.zeros(0)
    else:
        raise ScanError(path, "betas", f"expected 100 values (or 150 = 100 shape + 50 expression), got {len(betas)}")
    if len(expression) > 2 * N_EXPRESSION:
        raise ScanError(path, "expression", f"expected at most {2 * N_EXPRESSION} values, got {len(expression)}")
    pose_found = _first(data, "pose", "full_pose")
    if pose_found is None:
        raise ScanError(path, "pose", "missing (expected 15 axis-angle values: root, neck, jaw, eyes)")
    pose = _flat(path, pose_found[0], pose_found[1])
    if len(pose) != POSE_DIM:
        raise ScanError(
            path, "pose", f"expected {POSE_DIM} values (root, neck, jaw, left eye, right eye), got {len(pose)}"
        )
    scale_found = _first(data, "scale")
    scale = _flat(path, "scale", scale_found[1]) if scale_found else np.ones(1)
    if scale.size != 1 or not scale[0] > 0:
        raise ScanError(path, "scale", f"expected one positive number, got {scale.tolist()}")
    transl_found = _first(data, "transl", "translation", "trans")
    transl = _flat(path, transl_found[0], transl_found[1]) if transl_found else np.zeros(3)
    if transl.size != 3:
        raise ScanError(path, "transl", f"expected 3 values, got {transl.size}")
    betas_out = np.zeros(N_BETAS, np.float32)
    betas_out[: len(betas)] = betas
    exp_out = np.zeros(N_EXPRESSION, np.float32)
    k = min(N_EXPRESSION, len(expression))
    exp_out[:k] = expression[:k]
    return FlameParams(
        betas=betas_out,
        expression=exp_out,
        pose=pose.astype(np.float32),
        scale=float(scale[0]),
        transl=transl.astype(np.float32),
        source=str(path) if str(path) not in ("", ".") else "",
    )


def load_flame_params(path: str | Path) -> FlameParams:
    """Read FLAME parameters from ``.npz`` (no pickles), ``.json`` or ``.pkl`` (restricted unpickler).

    Raises:
        ScanError: unreadable file, refused pickle, or bad keys.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            try:
                with np.load(path, allow_pickle=False) as npz:
                    data: dict[str, Any] = {k: npz[k] for k in npz.files}
            except ValueError as err:
                raise ScanError(path, "file", f"npz holds pickled objects or is corrupt ({err})") from err
        elif suffix == ".json":
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (json.JSONDecodeError, UnicodeDecodeError) as err:
                raise ScanError(path, "file", f"not valid JSON ({err})") from err
            if not isinstance(data, dict):
                raise ScanError(path, "file", f"expected a JSON object, got {type(data).__name__}")
        elif suffix in (".pkl", ".pickle"):
            from pipeline.errors import UserError
            from pipeline.model.flame_pickle import load_flame_pickle

            try:
                data = load_flame_pickle(path)
            except UserError as err:
                raise ScanError(path, "file", err.message.removeprefix(f"{path}: ")) from err
        else:
            raise ScanError(path, "file", f"unsupported FLAME parameter format {suffix!r} (expected .npz, .json, .pkl)")
    except ScanError:
        raise
    except Exception as err:  # OSError, EOFError, zipfile.BadZipFile … from a missing or truncated file
        raise ScanError(path, "file", f"not readable ({type(err).__name__}: {err})") from err
    return flame_params_from_mapping(data, path)


def write_npz(path: str | Path, arrays: Mapping[str, np.ndarray], compress: bool = True) -> str:
    """Write arrays as an ``.npz`` with fixed zip timestamps (same arrays → same bytes), atomically.

    No pickles: object arrays are refused. Returns the sha256 of the written file.
    """
    import hashlib
    import zipfile

    path = Path(path)
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with atomic_path(path) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=method) as zf:
            for name in sorted(arrays):
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = method
                info.external_attr = 0o644 << 16
                with zf.open(info, "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.asanyarray(arrays[name]), allow_pickle=False)
        digest = hashlib.sha256(tmp.read_bytes()).hexdigest()
    return digest


def save_flame_params(path: str | Path, params: FlameParams) -> Path:
    """Write parameters as the contract's ``<id>_flame.npz`` (float32, no pickles), atomically."""
    path = Path(path)
    write_npz(path, params.arrays())
    return path
