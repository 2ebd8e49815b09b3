"""Loading a FLAME-layout head model (numpy only; the torch layer is `pipeline.model.flame`).

Sources, in this order: an explicit path → ``$FLAME_MODEL_PATH`` → the embedded default built
from MakeHuman (``pipeline/model/data/head_model.npz``, see its NOTICE.md). Accepted files: a real
FLAME 2020 ``generic_model.pkl`` / FLAME2023 pickle (through the restricted unpickler in
`pipeline.model.flame_pickle`, no chumpy needed) or an ``.npz`` with FLAME's keys.

FLAME layout kept exactly (V and F free): ``shapedirs`` (V, 3, 400) with identity columns
0..299 and expression columns 300..399; ``posedirs`` (V, 3, 36); ``J_regressor`` (5, V);
``weights`` (V, 5); ``kintree_table`` (2, 5). Geometry is in metres, Y up, face towards +Z.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.atomic import atomic_path
from pipeline.errors import UserError

EMBEDDED_MODEL = Path(__file__).parent / "data" / "head_model.npz"
ENV_VAR = "FLAME_MODEL_PATH"
N_JOINTS = 5
N_SHAPEDIRS = 400
N_IDENTITY_TOTAL = 300
N_POSEDIRS = 36
REQUIRED_KEYS = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table")


@dataclass(frozen=True)
class HeadModel:
    """A FLAME-layout head model as numpy arrays (metres, Y up, face towards +Z).

    Attributes:
        v_template: (V, 3) float32 template vertices.
        faces: (F, 3) int32 triangles.
        shapedirs: (V, 3, 400) float32; identity columns 0..299, expression 300..399.
        posedirs: (V, 3, 36) float32 pose-corrective offsets per pose-feature entry.
        j_regressor: (5, V) float32 dense joint regressor.
        weights: (V, 5) float32 skin weights, rows sum to 1.
        parents: (5,) int64 parent joint per joint, -1 for the root.
        uvs: (T, 2) float32 texture coordinates, or None.
        uv_faces: (F, 3) int32 per-face UV indices, or None.
        part_ids: (V,) int8 part index per vertex (into ``part_names``), or None.
        part_names: names of the parts, e.g. ("skin", "left_eye", "right_eye").
        face_mask: (V,) bool face region (forehead to chin, ear to ear), or None.
        landmarks: landmark name → vertex index.
        arkit_names: the 52 ARKit unit names, or () when the model has no ARKit map.
        arkit_to_expression: (52, 50) float32 ψ per ARKit unit, or None.
        arkit_to_pose: (52, 15) float32 FLAME pose (radians) per ARKit unit, or None.
        metadata: free-form facts about the file (source, licence, frame, units).
        sha256: hex digest of the file it was read from.
        source: where it came from (the path, plus "(embedded)" for the default).
    """

    v_template: np.ndarray
    faces: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    j_regressor: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    uvs: np.ndarray | None = None
    uv_faces: np.ndarray | None = None
    part_ids: np.ndarray | None = None
    part_names: tuple[str, ...] = ()
    face_mask: np.ndarray | None = None
    landmarks: dict[str, int] = field(default_factory=dict)
    arkit_names: tuple[str, ...] = ()
    arkit_to_expression: np.ndarray | None = None
    arkit_to_pose: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    sha256: str = ""
    source: str = ""

    @property
    def n_vertices(self) -> int:
        return int(self.v_template.shape[0])

    def identity_dirs(self, n: int = 100) -> np.ndarray:
        """(V, 3, n) float32: the first ``n`` identity columns (GANHead uses 100)."""
        return self.shapedirs[:, :, :n]

    def expression_dirs(self, n: int = 50) -> np.ndarray:
        """(V, 3, n) float32: the first ``n`` expression columns (300..300+n)."""
        return self.shapedirs[:, :, N_IDENTITY_TOTAL : N_IDENTITY_TOTAL + n]

    def save_npz(self, path: str | Path) -> Path:
        """Write the model as an ``.npz`` with FLAME's keys (plus the extras), atomically."""
        path = Path(path)
        arrays: dict[str, Any] = {
            "v_template": self.v_template,
            "f": self.faces,
            "shapedirs": self.shapedirs,
            "posedirs": self.posedirs,
            "J_regressor": self.j_regressor,
            "weights": self.weights,
            "kintree_table": np.stack([np.where(self.parents < 0, 2**32 - 1, self.parents), np.arange(N_JOINTS)]),
            "metadata": np.array(json.dumps(self.metadata, sort_keys=True)),
        }
        optional = {
            "vt": self.uvs,
            "ft": self.uv_faces,
            "part_ids": self.part_ids,
            "face_mask": self.face_mask,
            "arkit_to_expression": self.arkit_to_expression,
            "arkit_to_pose": self.arkit_to_pose,
        }
        arrays.update({k: v for k, v in optional.items() if v is not None})
        if self.part_names:
            arrays["part_names"] = np.array(self.part_names)
        if self.arkit_names:
            arrays["arkit_names"] = np.array(self.arkit_names)
        if self.landmarks:
            arrays["landmark_names"] = np.array(list(self.landmarks))
            arrays["landmark_indices"] = np.array(list(self.landmarks.values()), dtype=np.int64)
        with atomic_path(path, suffix=".npz") as tmp:  # with .npz, np.savez adds no extension
            np.savez_compressed(tmp, **arrays)
        return path


def resolve_model_path(path: str | Path | None = None) -> tuple[Path, bool]:
    """Which file to load: explicit path, then ``$FLAME_MODEL_PATH``, then the embedded model.

    Returns:
        The path and whether it is the embedded default.
    """
    if path is not None and str(path) != "":
        return Path(path), False
    env = os.environ.get(ENV_VAR, "")
    if env:
        return Path(env), False
    return EMBEDDED_MODEL, True


def _as_dense(value: Any) -> np.ndarray:
    if hasattr(value, "toarray"):
        return np.asarray(value.toarray())
    return np.asarray(value)


MAX_DENSE_VALUES = 1 << 28  # a sparse matrix that densifies to more than this is refused


def _numeric(path: Path, key: str, value: Any, dtype: Any) -> np.ndarray:
    """``value`` as a dense array of ``dtype``; one line naming the key when it does not hold numbers.

    Raises:
        UserError: the values are not numbers (strings, objects), or a sparse matrix is too large to densify.
    """
    shape = getattr(value, "shape", None)
    if hasattr(value, "toarray") and shape is not None and int(np.prod(shape, dtype=np.float64)) > MAX_DENSE_VALUES:
        raise UserError(f"{path}: {key}: sparse matrix of shape {tuple(shape)} is too large")
    try:
        arr = _as_dense(value)
    except (TypeError, ValueError) as err:
        raise UserError(f"{path}: {key}: expected an array of numbers ({err})") from err
    if arr.dtype.kind not in "biuf":
        raise UserError(f"{path}: {key}: expected an array of numbers, got values of type {arr.dtype}")
    return arr.astype(dtype)


def _read_raw(path: Path) -> dict[str, Any]:
    suffix = path.suffix.lower()
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except ValueError as err:
            raise UserError(f"{path}: npz holds pickled objects, which are refused ({err})") from err
        except (OSError, EOFError) as err:
            raise UserError(f"{path}: not a readable .npz ({err})") from err
    if suffix in (".pkl", ".pickle"):
        from pipeline.model.flame_pickle import load_flame_pickle

        return load_flame_pickle(path)
    raise UserError(f"{path}: unsupported head-model file type {suffix!r} (expected .pkl or .npz)")


def _check_shape(path: Path, key: str, arr: np.ndarray, shape: tuple[int | None, ...]) -> None:
    ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape, strict=True))
    if not ok:
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise UserError(f"{path}: {key}: expected shape {want}, got {tuple(arr.shape)}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise UserError(f"{path}: {key}: contains NaN or Inf")


def _parents_from_kintree(path: Path, kintree: np.ndarray) -> np.ndarray:
    parents = kintree[0].astype(np.int64)
    parents[parents >= N_JOINTS] = -1
    parents[0] = -1
    if not all(0 <= parents[i] < i for i in range(1, N_JOINTS)):
        raise UserError(f"{path}: kintree_table: parents {parents.tolist()} are not a FLAME tree")
    return parents


def head_model_from_arrays(raw: dict[str, Any], path: Path, sha256: str = "", source: str = "") -> HeadModel:
    """Validate FLAME-layout arrays (from a pickle or npz) and build a `HeadModel`.

    Raises:
        UserError: naming the file and key when a key is missing or has the wrong shape.
    """
    missing = [k for k in REQUIRED_KEYS if k not in raw]
    if missing:
        raise UserError(f"{path}: missing FLAME key(s) {', '.join(missing)}")
    v_template = _numeric(path, "v_template", raw["v_template"], np.float32)
    _check_shape(path, "v_template", v_template, (None, 3))
    n_v = v_template.shape[0]
    faces = _numeric(path, "f", raw["f"], np.int64)
    _check_shape(path, "f", faces, (None, 3))
    if faces.size and (faces.min() < 0 or faces.max() >= n_v):
        raise UserError(f"{path}: f: vertex index out of range 0..{n_v - 1}")
    shapedirs = _numeric(path, "shapedirs", raw["shapedirs"], np.float32)
    _check_shape(path, "shapedirs", shapedirs, (n_v, 3, N_SHAPEDIRS))
    posedirs = _numeric(path, "posedirs", raw["posedirs"], np.float32)
    _check_shape(path, "posedirs", posedirs, (n_v, 3, N_POSEDIRS))
    j_regressor = _numeric(path, "J_regressor", raw["J_regressor"], np.float32)
    _check_shape(path, "J_regressor", j_regressor, (N_JOINTS, n_v))
    weights = _numeric(path, "weights", raw["weights"], np.float32)
    _check_shape(path, "weights", weights, (n_v, N_JOINTS))
    kintree = _numeric(path, "kintree_table", raw["kintree_table"], np.int64)
    _check_shape(path, "kintree_table", kintree, (2, N_JOINTS))
    parents = _parents_from_kintree(path, kintree)

    def opt(key: str, dtype: Any) -> np.ndarray | None:
        return _numeric(path, key, raw[key], dtype) if key in raw else None

    uvs, uv_faces = opt("vt", np.float32), opt("ft", np.int32)
    if uv_faces is not None and uv_faces.shape != faces.shape:
        raise UserError(f"{path}: ft: expected shape {faces.shape} like f, got {uv_faces.shape}")
    landmarks: dict[str, int] = {}
    if "landmark_names" in raw and "landmark_indices" in raw:
        try:
            names, indices = raw["landmark_names"], raw["landmark_indices"]
            landmarks = {str(n): int(i) for n, i in zip(names, indices, strict=True)}
        except (TypeError, ValueError) as err:
            raise UserError(
                f"{path}: landmark_names/landmark_indices: expected names and integer indices ({err})"
            ) from err
    metadata: dict[str, Any] = {}
    if "metadata" in raw:
        try:
            metadata = json.loads(str(np.asarray(raw["metadata"])))
        except json.JSONDecodeError as err:
            raise UserError(f"{path}: metadata: not valid JSON ({err})") from err
    return HeadModel(
        v_template=v_template,
        faces=faces.astype(np.int32),
        shapedirs=shapedirs,
        posedirs=posedirs,
        j_regressor=j_regressor,
        weights=weights,
        parents=parents,
        uvs=uvs,
        uv_faces=uv_faces,
        part_ids=opt("part_ids", np.int8),
        part_names=tuple(str(n) for n in raw.get("part_names", ())),
        face_mask=opt("face_mask", bool),
        landmarks=landmarks,
        arkit_names=tuple(str(n) for n in raw.get("arkit_names", ())),
        arkit_to_expression=opt("arkit_to_expression", np.float32),
        arkit_to_pose=opt("arkit_to_pose", np.float32),
        metadata=metadata,
        sha256=sha256,
        source=source or str(path),
    )


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_head_model(path: str | Path | None = None) -> HeadModel:
    """Load a FLAME-layout head model: explicit path → ``$FLAME_MODEL_PATH`` → embedded default.

    Raises:
        UserError: the file does not exist, is not a FLAME model, or is a refused pickle.
    """
    resolved, embedded = resolve_model_path(path)
    if not resolved.is_file():
        origin = f"${ENV_VAR}" if path is None and not embedded else "head model"
        raise UserError(f"{resolved}: {origin} file not found")
    raw = _read_raw(resolved)
    source = f"{resolved} (embedded)" if embedded else str(resolved)
    return head_model_from_arrays(raw, resolved, sha256=file_sha256(resolved), source=source)


def model_digest(model: HeadModel) -> str:
    """sha256 of the head model: its file's digest, or (in-memory models) of its arrays."""
    if model.sha256:
        return model.sha256
    digest = hashlib.sha256(b"head-model-arrays")
    for arr in (model.v_template, model.faces, model.shapedirs, model.posedirs, model.j_regressor, model.weights,
                model.parents):  # fmt: skip
        a = np.ascontiguousarray(arr)
        digest.update(str((a.dtype.str, a.shape)).encode())
        digest.update(a.tobytes())
    return digest.hexdigest()
