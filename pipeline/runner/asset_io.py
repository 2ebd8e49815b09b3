"""An `AvatarAsset` as files: ``asset.json`` (structure) + ``arrays.bin`` (raw arrays) + textures.

How the ``asset`` artifact travels between stages and processes. No pickle: the JSON names each
array's dtype (from a fixed list), shape and byte range in the little-endian blob, so a stored
asset can only ever be read back as numbers. The bytes depend only on the asset (no timestamps,
no zip), so equal assets give equal files and equal artifact hashes.

The same format stores the model-side artifacts between stages (codes, surface, LODs, UVs):
`save_arrays` / `load_arrays` write named arrays and JSON facts as ``<name>.json`` +
``<name>.bin``.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.asset import AvatarAsset, BlendShape, LodMesh, RigMaps, Skeleton
from pipeline.atomic import atomic_write_bytes

FORMAT = 1
JSON_NAME = "asset.json"
BLOB_NAME = "arrays.bin"
_DTYPES = {"<f4", "<f8", "<i4", "<i8", "|i1", "|u1", "|b1", "<u4"}
_ALIGN = 16


class _Blob:
    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0

    def add(self, array: np.ndarray) -> dict[str, Any]:
        arr = np.ascontiguousarray(array)
        arr = arr.astype(arr.dtype.newbyteorder("<")) if arr.dtype.byteorder == ">" else arr
        dtype = arr.dtype.str
        if dtype not in _DTYPES:
            raise TypeError(f"asset_io: arrays of dtype {dtype} are not stored")
        pad = (-self.size) % _ALIGN
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        ref = {"dtype": dtype, "shape": list(arr.shape), "offset": self.size}
        data = arr.tobytes()
        self.parts.append(data)
        self.size += len(data)
        return ref


def _read_array(data: bytes, ref: dict[str, Any], where: Path, blob_name: str) -> np.ndarray:
    """The array ``ref`` (dtype, shape, offset) describes inside ``data``, copied to native byte order.

    Raises:
        ValueError: a dtype outside the fixed list, or a byte range outside the blob.
    """
    if not isinstance(ref, dict) or ref.get("dtype") not in _DTYPES:
        raise ValueError(f"{where}: dtype {ref.get('dtype') if isinstance(ref, dict) else ref!r} is not allowed")
    dtype = np.dtype(ref["dtype"])
    shape = [int(n) for n in ref["shape"]]
    if any(n < 0 for n in shape):
        raise ValueError(f"{where}: negative array shape {shape}")
    count = int(np.prod(shape, dtype=np.int64))
    offset = int(ref["offset"])
    end = offset + count * dtype.itemsize
    if offset < 0 or end > len(data):
        raise ValueError(f"{where}: an array lies outside {blob_name}")
    out = np.frombuffer(data, dtype=dtype, count=count, offset=offset).reshape(shape)
    return out.astype(dtype.newbyteorder("="), copy=True)


def save_arrays(
    folder: Path, arrays: Mapping[str, np.ndarray], facts: Mapping[str, Any] | None = None, name: str = "data"
) -> Path:
    """Write named arrays and JSON facts as ``<folder>/<name>.json`` + ``<folder>/<name>.bin``.

    Args:
        folder: the target folder (created), typically a stage's output folder.
        arrays: name → array (any shape; dtypes from the fixed list: float32/64, int8/32/64,
            uint8/32, bool). Names are stored sorted, so the bytes do not depend on insertion order.
        facts: JSON-ready facts stored beside them (no NaN).
        name: file stem.

    Returns:
        the ``.json`` path.

    Raises:
        TypeError: an array of a dtype that is not stored.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    blob = _Blob()
    refs = {key: blob.add(np.asarray(arrays[key])) for key in sorted(arrays)}
    doc = {"format": FORMAT, "arrays": refs, "facts": dict(facts or {}), "blob_bytes": blob.size}
    atomic_write_bytes(folder / f"{name}.bin", b"".join(blob.parts))
    text = json.dumps(doc, indent=1, sort_keys=True, allow_nan=False)
    atomic_write_bytes(folder / f"{name}.json", text.encode())
    return folder / f"{name}.json"


def load_arrays(folder: Path, name: str = "data") -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read what `save_arrays` wrote.

    Returns:
        (name → array in native byte order, the facts).

    Raises:
        ValueError: the files are not stored arrays (wrong format, dtype or byte range).
        FileNotFoundError: a file is missing.
    """
    folder = Path(folder)
    where = folder / f"{name}.json"
    doc = json.loads(where.read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not isinstance(doc.get("arrays"), dict):
        raise ValueError(f"{where}: not stored arrays of format {FORMAT}")
    data = (folder / f"{name}.bin").read_bytes()
    if len(data) != doc.get("blob_bytes"):
        raise ValueError(f"{folder / f'{name}.bin'}: expected {doc.get('blob_bytes')} bytes, found {len(data)}")
    arrays = {key: _read_array(data, ref, where, f"{name}.bin") for key, ref in doc["arrays"].items()}
    return arrays, dict(doc.get("facts") or {})


def save_asset(asset: AvatarAsset, folder: Path) -> Path:
    """Write ``asset`` into ``folder`` (created); textures outside it are copied to ``textures/``.

    Args:
        asset: the avatar (arrays as documented on `AvatarAsset`).
        folder: the target folder, typically a stage's output folder.

    Returns:
        the ``asset.json`` path.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    blob = _Blob()
    lods = []
    for lod in asset.lods:
        textures = {}
        for role, src in sorted(lod.textures.items()):
            src = Path(src).resolve()
            try:
                rel = src.relative_to(folder.resolve()).as_posix()
            except ValueError:
                rel = f"textures/{lod.name}_{role}{src.suffix}"
                (folder / "textures").mkdir(exist_ok=True)
                shutil.copyfile(src, folder / rel)
            textures[role] = rel
        lods.append(
            {
                "name": lod.name,
                "points": blob.add(lod.points),
                "faces": blob.add(lod.faces),
                "uvs": blob.add(lod.uvs),
                "uv_faces": blob.add(lod.uv_faces),
                "joint_indices": blob.add(lod.joint_indices),
                "joint_weights": blob.add(lod.joint_weights),
                "normals": None if lod.normals is None else blob.add(lod.normals),
                "blendshapes": [
                    {
                        "name": b.name,
                        "group": b.group,
                        "offsets": blob.add(b.offsets),
                        "point_indices": blob.add(b.point_indices),
                    }
                    for b in lod.blendshapes
                ],
                "textures": textures,
                "face_parts": {k: blob.add(v) for k, v in lod.face_parts.items()},
            }
        )
    skel = asset.skeleton
    doc = {
        "format": FORMAT,
        "asset_id": asset.asset_id,
        "lods": lods,
        "skeleton": {
            "joint_names": list(skel.joint_names),
            "parents": blob.add(np.asarray(skel.parents, dtype=np.int64)),
            "bind_transforms": blob.add(skel.bind_transforms),
            "rest_transforms": blob.add(skel.rest_transforms),
        },
        "rig_maps": None
        if asset.rig_maps is None
        else {
            "arkit_names": list(asset.rig_maps.arkit_names),
            "arkit_to_expression": blob.add(asset.rig_maps.arkit_to_expression),
            "arkit_to_pose": blob.add(asset.rig_maps.arkit_to_pose),
        },
        "metadata": asset.metadata,
        "blob_bytes": blob.size,
    }
    atomic_write_bytes(folder / BLOB_NAME, b"".join(blob.parts))
    text = json.dumps(doc, indent=1, sort_keys=True, allow_nan=False)
    atomic_write_bytes(folder / JSON_NAME, text.encode())
    return folder / JSON_NAME


def load_asset(folder: Path) -> AvatarAsset:
    """Read an asset written by `save_asset`; texture paths point into ``folder``.

    Raises:
        ValueError: the files are not a stored asset (wrong format, dtype or byte range).
    """
    folder = Path(folder)
    doc = json.loads((folder / JSON_NAME).read_text(encoding="utf-8"))
    if doc.get("format") != FORMAT:
        raise ValueError(f"{folder / JSON_NAME}: not a stored asset of format {FORMAT}")
    data = (folder / BLOB_NAME).read_bytes()
    if len(data) != doc["blob_bytes"]:
        raise ValueError(f"{folder / BLOB_NAME}: expected {doc['blob_bytes']} bytes, found {len(data)}")

    def arr(ref: dict[str, Any]) -> np.ndarray:
        return _read_array(data, ref, folder / JSON_NAME, BLOB_NAME)

    lods = [
        LodMesh(
            name=lod["name"],
            points=arr(lod["points"]),
            faces=arr(lod["faces"]),
            uvs=arr(lod["uvs"]),
            uv_faces=arr(lod["uv_faces"]),
            joint_indices=arr(lod["joint_indices"]),
            joint_weights=arr(lod["joint_weights"]),
            normals=None if lod["normals"] is None else arr(lod["normals"]),
            blendshapes=[
                BlendShape(b["name"], arr(b["offsets"]), arr(b["point_indices"]), b["group"])
                for b in lod["blendshapes"]
            ],
            textures={role: folder / rel for role, rel in lod["textures"].items()},
            face_parts={k: arr(v) for k, v in lod["face_parts"].items()},
        )
        for lod in doc["lods"]
    ]
    s = doc["skeleton"]
    skeleton = Skeleton(
        tuple(s["joint_names"]), arr(s["parents"]), arr(s["bind_transforms"]), arr(s["rest_transforms"])
    )
    r = doc["rig_maps"]
    rig = (
        None if r is None else RigMaps(tuple(r["arkit_names"]), arr(r["arkit_to_expression"]), arr(r["arkit_to_pose"]))
    )
    return AvatarAsset(doc["asset_id"], lods, skeleton, rig, doc["metadata"])
