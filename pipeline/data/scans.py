"""Real-scan ingest: read textured head scans and their FLAME parameters into the model frame.

Formats
    - OBJ (+ MTL + texture images): read by the parser here, so positions keep their own
      topology (a UV seam does not split vertices). Polygons are fan-triangulated; negative
      (relative) indices, ``v x y z r g b`` vertex colours and several materials are supported
      (several textures are packed into one atlas, a colour-only material becomes a solid tile;
      ``Kd`` is ignored where ``map_Kd`` is given, as most exporters write a default ``Kd``).
    - PLY (vertex colours, or a ``comment TextureFile``), GLB / glTF (base-colour texture ×
      factor, or ``COLOR_0``): read with trimesh, ``process=False`` so nothing is merged; glTF node
      transforms are applied.
    - FLAME parameters: ``.npz`` (``allow_pickle=False``), ``.json`` or ``.pkl`` (through the
      restricted unpickler `pipeline.model.flame_pickle.load_flame_pickle`), with the keys
      ``betas`` (≤ 100, or 150 = 100 shape + 50 expression when ``expression`` is absent; with
      ``expression`` given, longer shapes are cut to GANHead's first 100),
      ``expression`` (≤ 50; more are cut to GANHead's first 50), ``pose`` (15, radians axis-angle:
      root, neck, jaw, left eye, right eye), ``scale`` (default 1), ``transl`` (3, default 0).

Dataset layouts (`list_dataset`)
    - ours: ``DIR/index.csv`` (``id,identity,expression,hair_family``; without it, every
      sub-folder is a scan) and ``DIR/<id>/<id>.{obj,ply,glb,gltf}`` with an optional
      ``DIR/<id>/<id>_flame.{npz,json,pkl}``.
    - FaceVerse, as GANHead reads it: ``DIR/faceverse_dataset/<id>/<id>.obj`` and
      ``DIR/flame_params/<id>_flame.pkl``.

Ids are untrusted: they must match ``^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$`` and contain no ``..``;
a scan folder or referenced file must stay inside the dataset folder (texture paths that do not
exist are retried as a bare file name next to the OBJ, which rescues absolute paths written by
other machines).

Normalisation into the model frame (metres, Y up, face towards +Z, subject's left +X, origin at
the head model's root joint), recorded as `Normalization` (``v = scale · R · p + translation``)
so results map back to the scan's own frame and units:
    1. FaceVerse layout only: GANHead's steps (docs/data.md §2.1) first: flip y and z (R = diag(1, −1, −1))
       and subtract the z mid-range. FLAME parameters of that layout refer to this frame.
    2. With FLAME parameters: invert ``p_scan = scale · v + transl``, i.e. ``v = (p − transl) / scale``.
    3. Without (unfitted scans): detect the unit from the longest bbox side L: the one factor of
       1 (m), 0.1 (dm), 0.01 (cm) or 0.001 (mm) that makes L·factor fall in [0.1 m, 1 m) (a head is
       0.15-0.4 m tall, a bust up to ~0.6 m wide), then centre the bbox in x and z. The y axis is
       only scaled: a bust's height depends on where it was cut, so no y origin is guessed.
       The scan is assumed Y up, face +Z; `ganhead data fit-flame` estimates the rest.

A bad scan raises `ScanError` (``<path>: <field>: <what was wrong>``): unreadable or truncated,
NaN/Inf, no faces, index out of range, missing material or texture file, a flat or degenerate
sheet, or a mesh whose inside cannot be decided by the winding number
(`pipeline.data.occupancy.check_inside`). Inward-wound faces are flipped, with a warning.
Truncation shows as a malformed last OBJ record (too few corners, mixed or empty index forms),
an OBJ that ends inside a record while some of its vertices are used by no face, fewer PLY
records than the header declares, a binary length error, or a mesh missing enough faces that
its inside cannot be decided; a file cut exactly at a line break late in its face list can
still load as a nearly complete mesh.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.atomic import atomic_path

SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")
PARAM_SUFFIXES = (".npz", ".json", ".pkl")
INDEX_COLUMNS = ("id", "identity", "expression", "hair_family")
N_BETAS = 100
N_EXPRESSION = 50
POSE_DIM = 15
UNIT_FACTORS: tuple[tuple[float, str], ...] = ((1.0, "m"), (0.1, "dm"), (0.01, "cm"), (0.001, "mm"))
HEAD_EXTENT_M = (0.1, 1.0)  # longest bbox side of a head or bust, metres (unit detection)
FITTED_EXTENT_M = (0.05, 2.0)  # sanity range after applying FLAME scale/transl
MAX_TEXTURE_PIXELS = 1 << 26  # all textures of one scan together (float32 RGB: 768 MiB)
DEFAULT_KD = 0.8  # MTL's default diffuse colour, for faces without a material in a coloured file
FACEVERSE_FLIP = np.diag([1.0, -1.0, -1.0])


class ScanError(Exception):
    """A scan that cannot be used: ``<path>: <field>: <what was wrong>``."""

    def __init__(self, path: str | Path, field: str, what: str) -> None:
        self.path = str(path)
        self.field = field
        self.what = what
        super().__init__(self.line)

    @property
    def line(self) -> str:
        """The one-line reason."""
        return f"{self.path}: {self.field}: {self.what}"


@dataclass(frozen=True)
class SkippedScan:
    """A scan left out of a dataset run, with its one-line reason.

    Attributes:
        id: the scan id as found (may be unsafe; never used as a file name).
        path: the file or folder at fault.
        field: what in it was wrong (a key, a line, ``faces``, ``vertices`` …).
        reason: what was wrong.
    """

    id: str
    path: str
    field: str
    reason: str

    @property
    def line(self) -> str:
        """``<path>: <field>: <reason>``."""
        return f"{self.path}: {self.field}: {self.reason}"

    @classmethod
    def from_error(cls, scan_id: str, err: ScanError) -> SkippedScan:
        return cls(scan_id, err.path, err.field, err.what)

    def to_dict(self) -> dict[str, str]:
        return {"id": self.id, "path": self.path, "field": self.field, "reason": self.reason, "line": self.line}


def is_safe_id(scan_id: str) -> bool:
    """True when ``scan_id`` may become a file name: `SAFE_ID`, no ``..``."""
    return bool(SAFE_ID.match(scan_id)) and ".." not in scan_id


# ----------------------------------------------------------------------------------------------
# FLAME parameters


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


# ----------------------------------------------------------------------------------------------
# The scan


@dataclass(frozen=True)
class Normalization:
    """The map from the scan file's frame and units into the model frame: ``v = scale · R · p + translation``.

    Attributes:
        rotation: (3, 3) float64 proper rotation (identity, or FaceVerse's y/z flip).
        scale: model metres per scan unit.
        translation: (3,) float64 metres.
        rule: how it was chosen, e.g. ``"flame"`` or ``"units:mm, centred x/z"``.
    """

    rotation: np.ndarray
    scale: float
    translation: np.ndarray
    rule: str

    def to_model(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) scan-frame points → (N, 3) float64 model-frame points (metres)."""
        return self.scale * (np.asarray(points, np.float64) @ self.rotation.T) + self.translation

    def to_scan(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) model-frame points (metres) → (N, 3) float64 points in the scan file's frame and units."""
        return ((np.asarray(points, np.float64) - self.translation) / self.scale) @ self.rotation

    def to_dict(self) -> dict[str, Any]:
        return {
            "rotation": self.rotation.tolist(),
            "scale": self.scale,
            "translation": self.translation.tolist(),
            "rule": self.rule,
        }


@dataclass
class Scan:
    """One textured scan in the model frame.

    Attributes:
        id: the scan id (safe as a file name).
        vertices: (V, 3) float64 positions, model frame (metres, Y up, face +Z).
        faces: (F, 3) int64 triangles, wound outwards.
        vertex_colors: (V, 3) float32 RGB in [0, 1] as stored in the file (not linearised), or None.
        uvs: (T, 2) float32 texture coordinates (origin bottom-left, v up), or None.
        uv_faces: (F, 3) int64 indices into ``uvs`` per face corner, or None.
        texture: (H, W, 3) float32 RGB in [0, 1], row 0 at the top (v = 1), or None.
        flame: the FLAME parameters, or None (unfitted).
        source: the mesh file.
        normalization: what mapped the file's points into the model frame.
        files: every file that was read (mesh, materials, textures, parameters).
        layout: ``"ganhead"`` (ours) or ``"faceverse"``.
        warnings: things that were repaired or ignored (flipped faces, ignored face colours …).
    """

    id: str
    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None
    uvs: np.ndarray | None
    uv_faces: np.ndarray | None
    texture: np.ndarray | None
    flame: FlameParams | None
    source: Path
    normalization: Normalization
    files: tuple[Path, ...] = ()
    layout: str = "ganhead"
    warnings: tuple[str, ...] = ()

    @property
    def has_color(self) -> bool:
        """True when colours can be sampled (a texture with UVs, or vertex colours)."""
        return (self.texture is not None and self.uvs is not None) or self.vertex_colors is not None


@dataclass
class _MeshData:
    """A mesh as read, in the file's frame and units (internal)."""

    vertices: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray | None = None
    uvs: np.ndarray | None = None
    uv_faces: np.ndarray | None = None
    texture: np.ndarray | None = None
    files: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------
# Referenced files, textures, atlases


def _inside(path: Path, root: Path) -> bool:
    try:
        return path.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):
        return False


def _find_referenced(ref: str, base: Path, root: Path) -> Path | None:
    """A file named in an OBJ/MTL/PLY: relative to ``base``, else its bare name in ``base``; inside ``root``."""
    ref = ref.strip().strip('"').replace("\\", "/")
    if not ref:
        return None
    absolute = ref.startswith("/") or re.match(r"^[A-Za-z]:/", ref) is not None
    candidates = [Path(ref) if absolute else base / ref, base / ref.rsplit("/", 1)[-1]]
    for cand in candidates:
        if cand.is_file() and _inside(cand, root):
            return cand
    return None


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


# ----------------------------------------------------------------------------------------------
# OBJ


@dataclass
class _Material:
    name: str
    kd: tuple[float, float, float] | None = None
    map_kd: Path | None = None


_MAP_OPTION_ARGS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
                    "-mm": 2, "-texres": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3}  # fmt: skip


def _map_filename(tokens: list[str]) -> str:
    """The file name of a ``map_Kd [options] file`` statement (options and their numbers dropped)."""
    i = 0
    while i < len(tokens) and tokens[i].lower() in _MAP_OPTION_ARGS:
        n = _MAP_OPTION_ARGS[tokens[i].lower()]
        i += 1
        taken = 0
        while taken < n and i < len(tokens):
            if n == 3 and taken >= 1 and not re.match(r"^[-+]?[\d.]+(e[-+]?\d+)?$", tokens[i], re.I):
                break
            i += 1
            taken += 1
    return " ".join(tokens[i:])


def _parse_mtl(path: Path, root: Path, materials: dict[str, _Material]) -> None:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise ScanError(path, "file", f"not readable ({err})") from err
    current: _Material | None = None
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        key = parts[0].lower()
        if key == "newmtl":
            name = " ".join(parts[1:])
            current = materials.setdefault(name, _Material(name))
        elif current is None:
            continue
        elif key == "kd" and len(parts) >= 4:
            try:
                kd = tuple(float(x) for x in parts[1:4])
            except ValueError as err:
                raise ScanError(path, f"line {lineno}: Kd", f"expected 3 numbers, got {parts[1:4]}") from err
            if not all(math.isfinite(c) for c in kd):
                raise ScanError(path, f"line {lineno}: Kd", "contains NaN or Inf")
            current.kd = (float(kd[0]), float(kd[1]), float(kd[2]))
        elif key == "map_kd":
            ref = _map_filename(parts[1:])
            found = _find_referenced(ref, path.parent, root)
            if found is None:
                raise ScanError(path, "map_Kd", f"texture file {ref!r} not found")
            current.map_kd = found


_INT = re.compile(r"^[-+]?\d+$")


def _obj_index(token: str, count: int, path: Path, lineno: int, what: str) -> int:
    if not _INT.match(token):
        raise ScanError(path, f"line {lineno}", f"bad {what} index {token!r} (truncated file?)")
    i = int(token)
    if i == 0 or i > count or -i > count:
        raise ScanError(path, f"line {lineno}", f"{what} index {i} out of range 1..{count}")
    return i - 1 if i > 0 else count + i


def _obj_floats(rows: list[list[str]], path: Path, lines: list[int], what: str, n: int) -> np.ndarray:
    short = [i for i, r in enumerate(rows) if len(r) < n]
    if short:
        raise ScanError(path, f"line {lines[short[0]]}", f"a {what} record needs {n} numbers (truncated file?)")
    try:
        return np.array([r[:n] for r in rows], dtype=np.float64).reshape(-1, n)
    except ValueError:
        for i, r in enumerate(rows):
            try:
                [float(x) for x in r[:n]]
            except ValueError as err:
                raise ScanError(path, f"line {lines[i]}", f"{what}: not a number in {r[:n]}") from err
        raise


def read_obj(path: str | Path, root: str | Path | None = None) -> _MeshData:
    """Read an OBJ with its materials and textures (file frame and units).

    Args:
        path: the ``.obj`` file.
        root: folder that referenced files must stay inside (default: the OBJ's folder).

    Raises:
        ScanError: malformed records (also from a truncated file), missing MTL or texture files.
    """
    path = Path(path)
    root = Path(root) if root is not None else path.parent
    try:
        text = path.read_bytes().decode("utf-8", errors="replace")
    except OSError as err:
        raise ScanError(path, "file", f"not readable ({err})") from err
    v_rows: list[list[str]] = []
    v_lines: list[int] = []
    vt_rows: list[list[str]] = []
    vt_lines: list[int] = []
    fv: list[int] = []
    ft: list[int] = []
    fmat: list[int] = []
    mtllibs: list[tuple[int, str]] = []
    mat_names: list[str] = []
    mat_index: dict[str, int] = {}
    current = -1
    any_uv = False
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line or line[0] == "#":
            continue
        parts = line.split()
        if not parts:
            continue
        key = parts[0]
        if key == "v":
            v_rows.append(parts[1:])
            v_lines.append(lineno)
        elif key == "vt":
            vt_rows.append(parts[1:])
            vt_lines.append(lineno)
        elif key == "f":
            tokens = parts[1:]
            if len(tokens) < 3:
                raise ScanError(
                    path, f"line {lineno}", f"a face needs at least 3 vertices, got {len(tokens)} (truncated file?)"
                )
            split = [t.split("/") for t in tokens]
            form = (len(split[0]), len(split[0]) > 1 and split[0][1] != "")
            if any((len(s), len(s) > 1 and s[1] != "") != form for s in split):
                raise ScanError(path, f"line {lineno}", "mixed vertex reference forms in one face (truncated file?)")
            if form[0] > 3 or (form[0] == 3 and any(s[2] == "" for s in split)):
                raise ScanError(path, f"line {lineno}", f"bad vertex reference {tokens} (truncated file?)")
            vids = [_obj_index(s[0], len(v_rows), path, lineno, "vertex") for s in split]
            tids = [_obj_index(s[1], len(vt_rows), path, lineno, "texture") for s in split] if form[1] else None
            any_uv = any_uv or form[1]
            for k in range(1, len(vids) - 1):
                fv.extend((vids[0], vids[k], vids[k + 1]))
                if tids is not None:
                    ft.extend((tids[0], tids[k], tids[k + 1]))
                else:
                    ft.extend((-1, -1, -1))
                fmat.append(current)
        elif key == "usemtl":
            name = " ".join(parts[1:])
            if name not in mat_index:
                mat_index[name] = len(mat_names)
                mat_names.append(name)
            current = mat_index[name]
        elif key == "mtllib":
            mtllibs.append((lineno, line.split(None, 1)[1].strip() if len(parts) > 1 else ""))
    if not v_rows:
        raise ScanError(path, "vertices", "no vertex records (not an OBJ file?)")
    coords = _obj_floats(v_rows, path, v_lines, "vertex", 3)
    data = _MeshData(vertices=coords, faces=np.asarray(fv, np.int64).reshape(-1, 3), files=[path])
    if len(data.faces) == 0:
        raise ScanError(path, "faces", "no faces (a point cloud, or a file truncated before its faces)")
    last = text.rstrip("\r\n").rsplit("\n", 1)[-1].split(None, 1)
    if not text.endswith(("\n", "\r")) and last and last[0] in ("v", "vt", "vn", "f"):
        unused = len(coords) - len(np.unique(data.faces))
        if unused > max(1, 0.001 * len(coords)):
            raise ScanError(
                path, "file", f"ends inside a '{last[0]}' record and {unused} of {len(coords)} vertices are used by "
                "no face (truncated file?)"
            )  # fmt: skip
    if all(len(r) >= 6 for r in v_rows):
        colors = _obj_floats([r[3:6] for r in v_rows], path, v_lines, "vertex colour", 3)
        if colors.max(initial=0) > 1.0:
            colors = colors / 255.0
        data.vertex_colors = np.clip(colors, 0, 1).astype(np.float32)
    materials: dict[str, _Material] = {}
    for lineno, lib in mtllibs:
        found = _find_referenced(lib, path.parent, root)
        names = [lib]
        if found is None and " " in lib:  # several libraries on one line
            names = lib.split()
        for name in names:
            mtl = found if len(names) == 1 else _find_referenced(name, path.parent, root)
            if mtl is None:
                raise ScanError(path, f"line {lineno}: mtllib", f"material file {name!r} not found")
            data.files.append(mtl)
            _parse_mtl(mtl, root, materials)
    used = sorted(set(fmat))
    face_mat = np.asarray(fmat, np.int64)
    tiles: list[_Tile] = []
    face_tile = np.zeros(len(face_mat), np.int64)
    textured_any = False
    for mat in used:
        material = materials.get(mat_names[mat]) if mat >= 0 else None
        if mat >= 0 and material is None and materials:
            data.warnings.append(f"material {mat_names[mat]!r} is not defined in the MTL files")
        if material is not None and material.map_kd is not None:
            textured_any = True
            tile = _Tile(image=read_texture(material.map_kd))
            if material.map_kd not in data.files:
                data.files.append(material.map_kd)
        elif material is not None and material.kd is not None:
            tile = _Tile(color=material.kd)
        else:
            tile = _Tile(color=(DEFAULT_KD,) * 3)
        face_tile[face_mat == mat] = len(tiles)
        tiles.append(tile)
    uv_faces = np.asarray(ft, np.int64).reshape(-1, 3)
    if textured_any:
        textured_faces = np.array([t.image is not None for t in tiles])[face_tile]
        missing = textured_faces & (uv_faces < 0).any(axis=1)
        if missing.any():
            raise ScanError(
                path, "faces", f"{int(missing.sum())} faces of a textured material have no texture coordinates"
            )
        uvs = _obj_floats(vt_rows, path, vt_lines, "texture coordinate", 2) if any_uv else None
        total = sum(t.pixels().shape[0] * t.pixels().shape[1] for t in tiles)
        if total > MAX_TEXTURE_PIXELS:
            raise ScanError(path, "textures", f"{total} texture pixels in all is more than {MAX_TEXTURE_PIXELS}")
        data.texture, data.uvs, data.uv_faces = _build_atlas(tiles, face_tile, uvs, uv_faces)
    elif data.vertex_colors is None and any(t.color is not None for t in tiles) and materials:
        data.texture, data.uvs, data.uv_faces = _build_atlas(tiles, face_tile, None, None)
    return data


# ----------------------------------------------------------------------------------------------
# PLY, GLB, glTF (trimesh)


def _ply_header(path: Path) -> tuple[list[str], dict[str, int]]:
    """``comment TextureFile <name>`` entries and ``element <name> <count>`` counts of a PLY header."""
    refs: list[str] = []
    counts: dict[str, int] = {}
    try:
        with path.open("rb") as fh:
            for _ in range(500):
                raw = fh.readline()
                if not raw or raw.strip() == b"end_header":
                    break
                words = raw.decode("latin1").split(None, 2)
                if len(words) == 3 and words[0] == "comment" and words[1].lower() == "texturefile":
                    refs.append(words[2].strip())
                elif len(words) == 3 and words[0] == "element" and words[2].strip().isdigit():
                    counts[words[1]] = int(words[2])
    except OSError:
        pass
    return refs, counts


def _ply_texture_refs(path: Path) -> list[str]:
    """``comment TextureFile <name>`` entries of a PLY header."""
    return _ply_header(path)[0]


def _gltf_uris(path: Path) -> list[str]:
    """External buffer/image URIs of a ``.gltf`` JSON file (data: URIs excluded)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return []
    uris = []
    for key in ("buffers", "images"):
        for item in doc.get(key, []) if isinstance(doc, dict) else []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:"):
                uris.append(uri)
    return uris


def _trimesh_tile(mesh: Any) -> tuple[_Tile | None, np.ndarray | None, np.ndarray | None, str]:
    """Colour of one trimesh geometry: (tile, per-vertex uv, per-vertex colours, warning)."""
    from trimesh.visual.color import ColorVisuals
    from trimesh.visual.texture import TextureVisuals

    visual = mesh.visual
    if isinstance(visual, TextureVisuals):
        material = visual.material
        image = getattr(material, "baseColorTexture", None)
        factor = getattr(material, "baseColorFactor", None)
        if image is None:
            image = getattr(material, "image", None)
        scale = np.ones(3, np.float32)
        if factor is not None:
            scale = np.asarray(factor, np.float32)[:3] / 255.0
        uv = None if visual.uv is None else np.asarray(visual.uv, np.float64)
        if image is not None and uv is not None and len(uv) == len(mesh.vertices):
            rgb = _pil_to_rgb(image) * scale
            return _Tile(image=rgb.astype(np.float32)), uv, None, ""
        if factor is not None:
            return _Tile(color=tuple(float(c) for c in scale)), None, None, ""
        diffuse = getattr(material, "diffuse", None)
        if diffuse is not None:
            return _Tile(color=tuple(float(c) / 255.0 for c in np.asarray(diffuse)[:3])), None, None, ""
        return None, None, None, ""
    if isinstance(visual, ColorVisuals):
        if visual.kind == "vertex":
            return None, None, np.asarray(visual.vertex_colors, np.float32)[:, :3] / 255.0, ""
        if visual.kind == "face":
            return None, None, None, "face colours are not supported and were ignored"
    return None, None, None, ""


def read_trimesh(path: str | Path, root: str | Path | None = None) -> _MeshData:
    """Read a PLY, GLB or glTF file with trimesh (``process=False``), node transforms applied.

    Raises:
        ScanError: unreadable or truncated file, no triangle geometry, missing texture file.
    """
    import trimesh

    path = Path(path)
    root = Path(root) if root is not None else path.parent
    files = [path]
    suffix = path.suffix.lower()
    refs = _ply_texture_refs(path) if suffix == ".ply" else _gltf_uris(path) if suffix == ".gltf" else []
    for ref in refs:
        found = _find_referenced(ref, path.parent, root)
        if found is None:
            field_name = "TextureFile" if suffix == ".ply" else "uri"
            raise ScanError(path, field_name, f"referenced file {ref!r} not found")
        files.append(found)
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as err:  # trimesh raises many types on malformed input
        raise ScanError(
            path, "file", f"not a readable {suffix[1:].upper()} file ({type(err).__name__}: {err})"
        ) from err
    if isinstance(loaded, trimesh.Scene):
        geometries = loaded.dump(concatenate=False)
    else:
        geometries = [loaded]
    meshes = [g for g in geometries if isinstance(g, trimesh.Trimesh) and len(g.faces) > 0]
    if not meshes:
        raise ScanError(path, "faces", "no faces (a point cloud, or a file truncated before its faces)")
    if suffix == ".ply":  # trimesh reads a cut-off ASCII PLY without complaint: compare with the header
        declared = _ply_header(path)[1]
        for element, have in (("vertex", len(meshes[0].vertices)), ("face", len(meshes[0].faces))):
            if element in declared and have < declared[element]:
                raise ScanError(
                    path, "file", f"the header declares {declared[element]} {element} records, only {have} were read "
                    "(truncated file?)"
                )  # fmt: skip
    warnings: list[str] = []
    parts = []
    for mesh in meshes:
        tile, uv, vcol, warn = _trimesh_tile(mesh)
        if warn:
            warnings.append(warn)
        parts.append((np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64), tile, uv, vcol))
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    vertices = np.concatenate([p[0] for p in parts])
    faces = np.concatenate([p[1] + off for p, off in zip(parts, offsets, strict=True)])
    data = _MeshData(vertices=vertices, faces=faces, files=files, warnings=warnings)
    if all(p[4] is not None for p in parts):
        data.vertex_colors = np.clip(np.concatenate([p[4] for p in parts]), 0, 1).astype(np.float32)
    elif any(p[2] is not None for p in parts):
        tiles: list[_Tile] = []
        face_tile_parts, uv_parts, uvf_parts = [], [], []
        uv_offset = 0
        for _vertices, faces_i, tile, uv, vcol in parts:
            if tile is None:
                color = (DEFAULT_KD,) * 3 if vcol is None else tuple(float(c) for c in vcol.mean(axis=0))
                data.warnings.append("a part without a texture got a solid colour in the atlas")
                tile = _Tile(color=color)
            face_tile_parts.append(np.full(len(faces_i), len(tiles)))
            tiles.append(tile)
            if uv is not None:
                uv_parts.append(uv)
                uvf_parts.append(faces_i + uv_offset)
                uv_offset += len(uv)
            else:
                uvf_parts.append(np.full_like(faces_i, -1))
        uvs = np.concatenate(uv_parts) if uv_parts else None
        total = sum(t.pixels().shape[0] * t.pixels().shape[1] for t in tiles)
        if total > MAX_TEXTURE_PIXELS:
            raise ScanError(path, "textures", f"{total} texture pixels in all is more than {MAX_TEXTURE_PIXELS}")
        data.texture, data.uvs, data.uv_faces = _build_atlas(
            tiles, np.concatenate(face_tile_parts), uvs, np.concatenate(uvf_parts)
        )
    return data


# ----------------------------------------------------------------------------------------------
# Loading one scan


def _check_mesh(path: Path, data: _MeshData) -> None:
    v, f = data.vertices, data.faces
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ScanError(path, "vertices", f"expected (V, 3) positions, got shape {v.shape}")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise ScanError(
            path, "vertices", f"{int(bad.sum())} vertices have NaN/Inf coordinates (first: {int(np.argmax(bad))})"
        )
    if len(f) == 0:
        raise ScanError(path, "faces", "no faces")
    if f.min() < 0 or f.max() >= len(v):
        raise ScanError(path, "faces", f"vertex index out of range 0..{len(v) - 1}")
    if data.vertex_colors is not None:
        if data.vertex_colors.shape != (len(v), 3):
            raise ScanError(path, "vertex_colors", f"expected ({len(v)}, 3), got {data.vertex_colors.shape}")
        if not np.isfinite(data.vertex_colors).all():
            raise ScanError(path, "vertex_colors", "contains NaN or Inf")
    if data.uvs is not None:
        if not np.isfinite(data.uvs).all():
            raise ScanError(path, "uvs", "texture coordinates contain NaN or Inf")
        if data.uv_faces is None or data.uv_faces.shape != f.shape or data.uv_faces.max() >= len(data.uvs):
            raise ScanError(path, "uv_faces", "texture coordinate indices do not match the faces")
    if data.texture is not None and not np.isfinite(data.texture).all():
        raise ScanError(path, "texture", "contains NaN or Inf")


def _normalization(path: Path, vertices: np.ndarray, params: FlameParams | None, layout: str) -> Normalization:
    used = vertices
    rotation = np.eye(3)
    pre = np.zeros(3)
    rules = []
    if layout == "faceverse":
        rotation = FACEVERSE_FLIP.copy()
        flipped = used @ rotation.T
        pre = np.array([0.0, 0.0, -(flipped[:, 2].max() + flipped[:, 2].min()) / 2])
        rules.append("faceverse: flip y/z, centre z")
    if params is not None:
        scale = 1.0 / params.scale
        translation = (pre - params.transl.astype(np.float64)) / params.scale
        rules.append("flame: (p - transl) / scale")
    else:
        extent = float((used.max(axis=0) - used.min(axis=0)).max())
        unit = next(((f, n) for f, n in UNIT_FACTORS if HEAD_EXTENT_M[0] <= extent * f < HEAD_EXTENT_M[1]), None)
        if unit is None:
            raise ScanError(
                path,
                "vertices",
                f"the scan is {extent:.4g} units across; no unit (m, dm, cm, mm) makes that "
                f"{HEAD_EXTENT_M[0]}-{HEAD_EXTENT_M[1]} m, as a head or bust is",
            )
        scale = unit[0]
        moved = used @ rotation.T + pre
        lo, hi = moved.min(axis=0), moved.max(axis=0)
        centre = (lo + hi) / 2
        translation = scale * (pre - np.array([centre[0], 0.0, centre[2]]))
        rules.append(f"units: {unit[1]}, bbox centred in x/z")
    return Normalization(rotation, float(scale), translation, "; ".join(rules))


def load_scan(
    mesh_path: str | Path,
    params_path: str | Path | None = None,
    *,
    scan_id: str | None = None,
    layout: str = "ganhead",
    root: str | Path | None = None,
    check_inside: bool = True,
) -> Scan:
    """Read one scan and its FLAME parameters, validate it and move it into the model frame.

    Args:
        mesh_path: ``.obj``, ``.ply``, ``.glb`` or ``.gltf`` file.
        params_path: FLAME parameters (``.npz``, ``.json``, ``.pkl``), or None for an unfitted scan.
        scan_id: the id (default: the file stem); must be safe as a file name.
        layout: ``"ganhead"`` or ``"faceverse"`` (selects GANHead's flip, see the module docstring).
        root: folder that referenced files must stay inside (default: the mesh's folder).
        check_inside: run the winding-number decidability check (and flip inward-wound faces).

    Returns:
        The `Scan`, in the model frame.

    Raises:
        ScanError: with the one-line reason.
    """
    from pipeline.data.occupancy import check_inside as run_inside_check

    mesh_path = Path(mesh_path)
    scan_id = scan_id if scan_id is not None else mesh_path.stem
    if not is_safe_id(scan_id):
        raise ScanError(mesh_path, "id", f"{scan_id!r} is not a safe scan id ({SAFE_ID.pattern}, no '..')")
    if layout not in ("ganhead", "faceverse"):
        raise ValueError(f"layout: expected 'ganhead' or 'faceverse', got {layout!r}")
    suffix = mesh_path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise ScanError(
            mesh_path, "format", f"unsupported mesh format {suffix!r} (expected {', '.join(MESH_SUFFIXES)})"
        )
    if not mesh_path.is_file():
        raise ScanError(mesh_path, "file", "not found")
    data = read_obj(mesh_path, root) if suffix == ".obj" else read_trimesh(mesh_path, root)
    _check_mesh(mesh_path, data)
    params = None
    if params_path is not None:
        params = load_flame_params(params_path)
        data.files.append(Path(params_path))
    norm = _normalization(mesh_path, data.vertices, params, layout)
    vertices = norm.to_model(data.vertices)
    faces = data.faces
    uv_faces = data.uv_faces
    if params is not None:
        extent = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
        if not FITTED_EXTENT_M[0] <= extent <= FITTED_EXTENT_M[1]:
            raise ScanError(
                params_path or mesh_path,
                "scale",
                f"with scale {params.scale:g} and transl {params.transl.tolist()} the scan is {extent:.3g} m across; "
                f"expected a head ({FITTED_EXTENT_M[0]}-{FITTED_EXTENT_M[1]} m)",
            )
    warnings = list(data.warnings)
    if check_inside:
        result = run_inside_check(vertices, faces)
        if not result.decidable:
            raise ScanError(mesh_path, "faces", result.reason)
        if result.inverted:
            faces = faces[:, ::-1].copy()
            uv_faces = None if uv_faces is None else uv_faces[:, ::-1].copy()
            warnings.append("faces were wound inwards and have been flipped")
    return Scan(
        id=scan_id,
        vertices=vertices,
        faces=np.ascontiguousarray(faces, np.int64),
        vertex_colors=data.vertex_colors,
        uvs=data.uvs,
        uv_faces=uv_faces,
        texture=data.texture,
        flame=params,
        source=mesh_path,
        normalization=norm,
        files=tuple(dict.fromkeys(data.files)),
        layout=layout,
        warnings=tuple(dict.fromkeys(warnings)),
    )


# ----------------------------------------------------------------------------------------------
# Datasets


@dataclass(frozen=True)
class ScanEntry:
    """A scan found in a dataset folder (not read yet).

    Attributes:
        id: safe scan id.
        index: position in the dataset (index.csv order, else sorted folder names).
        mesh_path: the mesh file.
        params_path: the FLAME parameter file, or None.
        layout: ``"ganhead"`` or ``"faceverse"``.
        root: the dataset folder (referenced files must stay inside it).
        identity, expression, hair_family: the index.csv columns ("" when absent).
    """

    id: str
    index: int
    mesh_path: Path
    params_path: Path | None
    layout: str
    root: Path
    identity: str = ""
    expression: str = ""
    hair_family: str = ""

    def load(self, check_inside: bool = True) -> Scan:
        """`load_scan` of this entry."""
        return load_scan(
            self.mesh_path, self.params_path, scan_id=self.id, layout=self.layout, root=self.root,
            check_inside=check_inside,
        )  # fmt: skip

    def files(self) -> list[Path]:
        """The files this scan is made of, found without reading the mesh (for content hashes).

        Mesh, MTL libraries and their textures (OBJ), texture files (PLY), external buffers and
        images (glTF), and the FLAME parameter file; referenced files that do not exist are left
        out (loading the scan reports them).
        """
        out = [self.mesh_path]
        suffix = self.mesh_path.suffix.lower()
        base = self.mesh_path.parent
        if suffix == ".obj":
            try:
                raw = self.mesh_path.read_bytes()
            except OSError:
                raw = b""
            for match in re.finditer(rb"^[ \t]*mtllib[ \t]+(.+?)[ \t]*\r?$", raw, re.M):
                lib = match.group(1).decode("utf-8", "replace")
                found = _find_referenced(lib, base, self.root)
                for mtl in [found] if found else [_find_referenced(n, base, self.root) for n in lib.split()]:
                    if mtl is None:
                        continue
                    out.append(mtl)
                    try:
                        text = mtl.read_text(encoding="utf-8", errors="replace")
                    except OSError:
                        continue
                    for line in text.splitlines():
                        parts = line.split()
                        if parts and parts[0].lower() == "map_kd":
                            tex = _find_referenced(_map_filename(parts[1:]), mtl.parent, self.root)
                            if tex is not None:
                                out.append(tex)
        elif suffix in (".ply", ".gltf"):
            refs = _ply_texture_refs(self.mesh_path) if suffix == ".ply" else _gltf_uris(self.mesh_path)
            out.extend(p for p in (_find_referenced(r, base, self.root) for r in refs) if p is not None)
        if self.params_path is not None:
            out.append(self.params_path)
        return list(dict.fromkeys(out))


@dataclass(frozen=True)
class DatasetListing:
    """What `list_dataset` found: the scans to read and those already skipped (bad ids, missing files)."""

    root: Path
    layout: str
    entries: list[ScanEntry]
    skipped: list[SkippedScan]


@dataclass(frozen=True)
class DatasetScan:
    """One result of `iter_dataset`: a loaded scan, or why it was skipped.

    Attributes:
        id: the scan id as found.
        entry: the dataset entry, or None when the id itself was rejected.
        scan: the loaded scan, or None when skipped.
        skipped: the reason, or None when loaded.
    """

    id: str
    entry: ScanEntry | None
    scan: Scan | None
    skipped: SkippedScan | None


def _read_index(index_path: Path) -> list[dict[str, str]]:
    from pipeline.errors import UserError

    try:
        with index_path.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or "id" not in [c.strip() for c in reader.fieldnames]:
                raise UserError(f"{index_path}: id: missing column (expected {','.join(INDEX_COLUMNS)})")
            return [{(k or "").strip(): (v or "").strip() for k, v in row.items() if k is not None} for row in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise UserError(f"{index_path}: not a readable CSV file ({err})") from err


def _pick(folder: Path, names: list[str]) -> Path | None:
    try:
        present = {p.name.lower(): p for p in folder.iterdir() if p.is_file()}
    except OSError:
        return None
    for name in names:
        if name.lower() in present:
            return present[name.lower()]
    return None


def list_dataset(root: str | Path) -> DatasetListing:
    """Find the scans of a dataset folder (ours or the FaceVerse layout) without reading them.

    Raises:
        UserError: the folder does not exist, or its index.csv has no ``id`` column.
    """
    from pipeline.errors import UserError

    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: dataset folder not found")
    faceverse = (root / "faceverse_dataset").is_dir()
    layout = "faceverse" if faceverse else "ganhead"
    scans_dir = root / "faceverse_dataset" if faceverse else root
    params_dir = root / "flame_params" if faceverse else None
    index_path = root / "index.csv"
    rows: list[dict[str, str]]
    if index_path.is_file():
        rows = _read_index(index_path)
        origin = index_path
    else:
        names = sorted(p.name for p in scans_dir.iterdir() if p.is_dir() and not p.name.startswith((".", "_")))
        rows = [{"id": n} for n in names]
        origin = scans_dir
    entries: list[ScanEntry] = []
    skipped: list[SkippedScan] = []
    seen: set[str] = set()
    for row_no, row in enumerate(rows, 1):
        scan_id = row.get("id", "")
        where = f"row {row_no}: id" if origin == index_path else "id"
        if not is_safe_id(scan_id):
            what = f"{scan_id!r} is not a safe scan id ({SAFE_ID.pattern}, no '..', no path separators)"
            skipped.append(
                SkippedScan(scan_id, str(origin if origin == index_path else scans_dir / scan_id), where, what)
            )
            continue
        if scan_id in seen:
            skipped.append(SkippedScan(scan_id, str(origin), where, f"duplicate id {scan_id!r}"))
            continue
        seen.add(scan_id)
        folder = scans_dir / scan_id
        if not folder.is_dir():
            skipped.append(SkippedScan(scan_id, str(folder), "folder", "not found"))
            continue
        if not _inside(folder, root):
            skipped.append(SkippedScan(scan_id, str(folder), "folder", "resolves outside the dataset folder"))
            continue
        mesh = _pick(folder, [scan_id + s for s in MESH_SUFFIXES])
        if mesh is None:
            others = sorted(p.name for p in folder.iterdir() if p.is_file() and p.stem == scan_id)
            others = [
                n for n in others if Path(n).suffix.lower() not in (".mtl", ".png", ".jpg", ".jpeg", *PARAM_SUFFIXES)
            ]
            if others:
                what = f"unsupported mesh format {Path(others[0]).suffix!r} (expected {', '.join(MESH_SUFFIXES)})"
                skipped.append(SkippedScan(scan_id, str(folder / others[0]), "format", what))
            else:
                expected = ", ".join(scan_id + s for s in MESH_SUFFIXES)
                skipped.append(SkippedScan(scan_id, str(folder), "mesh", f"no mesh file (expected one of {expected})"))
            continue
        param_names = [f"{scan_id}_flame{s}" for s in PARAM_SUFFIXES]
        params = _pick(params_dir, param_names) if params_dir is not None and params_dir.is_dir() else None
        if params_dir is None:
            params = _pick(folder, param_names)
        if params is not None and not _inside(params, root):
            skipped.append(SkippedScan(scan_id, str(params), "flame", "resolves outside the dataset folder"))
            continue
        entries.append(
            ScanEntry(
                id=scan_id,
                index=row_no - 1,
                mesh_path=mesh,
                params_path=params,
                layout=layout,
                root=root,
                identity=row.get("identity", ""),
                expression=row.get("expression", ""),
                hair_family=row.get("hair_family", ""),
            )
        )
    return DatasetListing(root=root, layout=layout, entries=entries, skipped=skipped)


def iter_dataset(root: str | Path, *, check_inside: bool = True) -> Iterator[DatasetScan]:
    """Read every scan of a dataset folder in order; bad ones come back as skipped with a reason.

    Scans rejected while listing (bad ids, missing folders, unknown formats) come first, then
    each entry in dataset order. Nothing is raised for a bad scan; the caller collects
    ``result.skipped`` into its report.

    Raises:
        UserError: the folder does not exist, or its index.csv has no ``id`` column.
    """
    listing = list_dataset(root)
    for skip in listing.skipped:
        yield DatasetScan(skip.id, None, None, skip)
    for entry in listing.entries:
        try:
            scan = entry.load(check_inside=check_inside)
        except ScanError as err:
            yield DatasetScan(entry.id, entry, None, SkippedScan.from_error(entry.id, err))
        else:
            yield DatasetScan(entry.id, entry, scan, None)
