"""Per-avatar code files: written here (`write_codes`, for ``ganhead sample`` / ``ganhead fit``), read here
(`read_codes`, for ``ganhead build``'s ``read_codes`` stage).

Layout: ``DIR/<id>/<id>_codes.safetensors`` (what `write_codes` writes) or
``DIR/<id>/<id>_codes.npz``, holding 1-d float arrays ``z_shape``, ``z_detail``, ``z_color`` and
optionally ``betas`` (≤ 100; absent = 0, a sampled avatar in the mean shape) plus ``expression``
and ``pose`` (ignored here). Safetensors files may carry JSON metadata under ``"ganhead"``
(``seed``, ``index``, ``scan``…). Both formats are read as data only (no pickles).
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import UserError

SUFFIXES = ("_codes.safetensors", "_codes.npz")
REQUIRED = ("z_shape", "z_detail", "z_color")
_ID = re.compile(r"[^A-Za-z0-9_]")


@dataclass
class AvatarCodes:
    """One avatar's codes.

    Attributes:
        avatar_id: sanitised id (a USD prim and file name).
        z_shape: (n_s,) float32.
        z_detail: (n_d,) float32.
        z_color: (n_c,) float32.
        betas: (100,) float64 identity β (zeros when the file has none).
        path: the file read.
        info: metadata from the file (``seed``, ``index``, ``scan``…).
    """

    avatar_id: str
    z_shape: np.ndarray
    z_detail: np.ndarray
    z_color: np.ndarray
    betas: np.ndarray
    path: Path
    info: dict[str, Any] = field(default_factory=dict)


def sanitize_id(name: str) -> str:
    """A USD-safe identifier from a folder or file name (other characters become ``_``)."""
    ident = _ID.sub("_", name) or "avatar"
    return ident if not ident[0].isdigit() else f"a_{ident}"


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    if path.name.endswith(".safetensors"):
        from safetensors import safe_open

        try:
            with safe_open(str(path), framework="numpy") as f:
                arrays = {k: f.get_tensor(k) for k in f.keys()}
                meta = f.metadata() or {}
        except Exception as err:  # safetensors raises its own error types
            raise UserError(f"{path}: not a readable safetensors file ({err})") from err
        try:
            info = json.loads(meta.get("ganhead", "{}"))
        except json.JSONDecodeError:
            info = {}
        return arrays, info if isinstance(info, dict) else {}
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except (OSError, ValueError) as err:
        raise UserError(f"{path}: not a readable .npz file ({err})") from err
    info: dict[str, Any] = {}
    for key in ("seed", "index"):  # provenance an .npz may carry as 0-d arrays
        value = arrays.pop(key, None)
        if value is not None and value.shape == () and value.dtype.kind in "iu":
            info[key] = int(value)
    scan = arrays.pop("scan", None)
    if scan is not None and scan.shape == () and scan.dtype.kind == "U":
        info["scan"] = str(scan)
    return arrays, info


def write_codes(path: str | Path, codes: Any, metadata: dict[str, Any], extra: dict[str, Any] | None = None) -> Path:
    """Write one avatar's codes as ``<id>_codes.safetensors`` (atomically), the format `read_codes` reads.

    Args:
        path: the file to write.
        codes: anything with ``z_shape``, ``z_detail``, ``z_color`` (arrays or tensors; flattened).
        metadata: JSON facts stored under the ``"ganhead"`` metadata key (seed, index, scan …).
        extra: further 1-d arrays (``betas`` (≤ 100), ``expression``, ``pose``), float32.
    """
    from safetensors.numpy import save_file

    from pipeline.atomic import atomic_path

    def flat(value: Any) -> np.ndarray:
        if hasattr(value, "detach"):
            value = value.detach().cpu().numpy()
        return np.ascontiguousarray(np.asarray(value, dtype=np.float32).reshape(-1))

    arrays = {name: flat(getattr(codes, name)) for name in REQUIRED}
    arrays.update({name: flat(value) for name, value in (extra or {}).items()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        save_file(arrays, str(tmp), metadata={"ganhead": json.dumps(metadata, sort_keys=True)})
    return path


def codes_id(path: str | Path) -> str:
    """The avatar id a codes file names: its name without ``_codes.safetensors|npz``, sanitised."""
    stem = Path(path).name
    for suffix in SUFFIXES:
        if stem.endswith(suffix):
            stem = stem[: -len(suffix)]
    return sanitize_id(stem)


def read_codes(path: str | Path, avatar_id: str | None = None) -> AvatarCodes:
    """Read one codes file.

    Args:
        path: ``<id>_codes.safetensors`` or ``<id>_codes.npz``.
        avatar_id: id to use; None = the file name without the suffix.

    Raises:
        UserError: unreadable file, a missing or non-finite array, or more than 100 betas.
    """
    path = Path(path)
    arrays, info = _read(path)
    for key in REQUIRED:
        if key not in arrays:
            raise UserError(f"{path}: {key}: missing (expected arrays {', '.join(REQUIRED)} and optional betas)")
    out: dict[str, np.ndarray] = {}
    for key in (*REQUIRED, "betas"):
        if key not in arrays:
            continue
        value = np.asarray(arrays[key], dtype=np.float64).reshape(-1)
        if not np.isfinite(value).all():
            raise UserError(f"{path}: {key}: expected finite values")
        out[key] = value
    betas = out.get("betas", np.zeros(100))
    if betas.shape[0] > 100:
        raise UserError(f"{path}: betas: expected at most 100 values, got {betas.shape[0]}")
    return AvatarCodes(
        avatar_id=sanitize_id(avatar_id) if avatar_id else codes_id(path),
        z_shape=out["z_shape"].astype(np.float32),
        z_detail=out["z_detail"].astype(np.float32),
        z_color=out["z_color"].astype(np.float32),
        betas=np.pad(betas, (0, 100 - betas.shape[0])),
        path=path,
        info=info,
    )


def find_codes(source: str | Path) -> list[Path]:
    """Codes files under ``source``: the file itself, or ``<id>/<id>_codes.*`` in a folder (sorted).

    Raises:
        UserError: ``source`` does not exist or holds no codes file.
    """
    src = Path(source)
    if src.is_file():
        return [src]
    if not src.is_dir():
        raise UserError(f"{src}: --from: no such file or folder")
    found: list[Path] = []
    for folder in sorted(p for p in src.iterdir() if p.is_dir()):
        for suffix in SUFFIXES:
            candidate = folder / f"{folder.name}{suffix}"
            if candidate.is_file():
                found.append(candidate)
                break
    if not found:
        raise UserError(
            f"{src}: --from: no <id>/<id>_codes.safetensors or <id>/<id>_codes.npz files "
            "(write them with `ganhead sample`)"
        )
    return found


def latent_hash(codes: AvatarCodes) -> str:
    """sha256 (hex, first 16) over the codes and β as float32."""
    digest = hashlib.sha256()
    for arr in (codes.z_shape, codes.z_detail, codes.z_color, codes.betas):
        digest.update(np.ascontiguousarray(arr, dtype=np.float32).tobytes())
    return digest.hexdigest()[:16]
