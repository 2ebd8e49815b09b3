"""A minimal glTF 2.0 binary (GLB) builder: one buffer, typed accessors, sparse accessors.

The glTF JSON is kept as plain dicts; `GlbBuilder` appends numpy arrays to the single binary
buffer (each buffer view 4-byte aligned, as the spec requires for vertex data) and records the
matching ``bufferViews`` and ``accessors``. `GlbBuilder.write` packs header, JSON chunk and BIN
chunk and writes the file atomically.
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.atomic import atomic_write_bytes

GLB_MAGIC = 0x46546C67  # "glTF"
CHUNK_JSON = 0x4E4F534A  # "JSON"
CHUNK_BIN = 0x004E4942  # "BIN\0"

ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963

_COMPONENT_TYPES: dict[np.dtype, int] = {
    np.dtype(np.int8): 5120,
    np.dtype(np.uint8): 5121,
    np.dtype(np.int16): 5122,
    np.dtype(np.uint16): 5123,
    np.dtype(np.uint32): 5125,
    np.dtype(np.float32): 5126,
}
_TYPES: dict[tuple[int, ...], str] = {
    (): "SCALAR",
    (2,): "VEC2",
    (3,): "VEC3",
    (4,): "VEC4",
    (4, 4): "MAT4",
}


def _pad4(n: int) -> int:
    return (4 - n % 4) % 4


class GlbBuilder:
    """Collects the glTF JSON document and its single binary buffer.

    Attributes:
        gltf: the glTF JSON document as nested dicts and lists; callers add nodes, meshes, etc.
    """

    def __init__(self, generator: str) -> None:
        self.gltf: dict[str, Any] = {
            "asset": {"version": "2.0", "generator": generator},
            "buffers": [],
            "bufferViews": [],
            "accessors": [],
        }
        self._chunks: list[bytes] = []
        self._length = 0
        self._index_views: dict[bytes, int] = {}  # sha256 of sparse indices → their buffer view

    def _append(self, key: str, item: dict[str, Any]) -> int:
        self.gltf.setdefault(key, []).append(item)
        return len(self.gltf[key]) - 1

    def add(self, key: str, item: dict[str, Any]) -> int:
        """Append ``item`` to the top-level array ``key`` (``nodes``, ``meshes``, …); returns its index."""
        return self._append(key, item)

    def buffer_view(self, data: bytes, target: int | None = None, byte_stride: int | None = None) -> int:
        """Append raw bytes as a new 4-byte aligned buffer view; returns the view index."""
        pad = _pad4(self._length)
        if pad:
            self._chunks.append(b"\x00" * pad)
            self._length += pad
        view: dict[str, Any] = {"buffer": 0, "byteOffset": self._length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        if byte_stride is not None:
            view["byteStride"] = byte_stride
        self._chunks.append(data)
        self._length += len(data)
        return self._append("bufferViews", view)

    def accessor(
        self,
        array: np.ndarray,
        *,
        target: int | None = None,
        bounds: bool = False,
        normalized: bool = False,
        components: int | None = None,
    ) -> int:
        """Store ``array`` (N, *element_shape) in its own buffer view; returns the accessor index.

        Args:
            array: (N,), (N, 2|3|4) or (N, 4, 4) array of a glTF component dtype (float32,
                uint8/16/32, int8/16). MAT4 elements are given row-major in numpy and stored
                column-major, as glTF requires.
            target: ``ARRAY_BUFFER`` for vertex attributes, ``ELEMENT_ARRAY_BUFFER`` for indices.
            bounds: write per-component ``min``/``max`` (required for POSITION and animation input).
            normalized: the accessor's ``normalized`` flag (integer data read as [0, 1] or [-1, 1]).
            components: read only the first this many components of each (N, k) row (a VEC3 stored
                in 4-byte rows, as vertex attributes of 1-byte components must be aligned).
        """
        array = np.ascontiguousarray(array)
        comp = _COMPONENT_TYPES[array.dtype]
        element = tuple(array.shape[1:])
        stored = np.ascontiguousarray(np.swapaxes(array, 1, 2)) if element == (4, 4) else array
        stride = None
        if target == ARRAY_BUFFER and element and stored.itemsize * int(np.prod(element)) % 4 == 0:
            stride = stored.itemsize * int(np.prod(element))
        if components is not None:
            element = (components,)
            array = array[:, :components]
        view = self.buffer_view(stored.tobytes(), target=target, byte_stride=stride)
        acc: dict[str, Any] = {
            "bufferView": view,
            "componentType": comp,
            "count": int(array.shape[0]),
            "type": _TYPES[element],
        }
        if normalized:
            acc["normalized"] = True
        if bounds:
            acc.update(_bounds(array))
        return self._append("accessors", acc)

    def sparse_accessor(self, count: int, indices: np.ndarray, values: np.ndarray, quantize: bool = False) -> int:
        """A VEC3 accessor of ``count`` zeros except ``values`` at ``indices`` (glTF sparse storage).

        Args:
            count: number of elements of the full accessor (the primitive's vertex count).
            indices: (K,) strictly increasing vertex indices, K >= 1.
            values: (K, 3) float32 values at those vertices (metres for morph targets).
            quantize: store the values as normalised int16 (``KHR_mesh_quantization``: a value v
                is written as round(v · 32767), read back as n / 32767, so |v| must stay below 1;
                the step is 1/32767 ≈ 0.03 mm for metres). The caller declares the extension.

        Returns:
            The accessor index. ``min``/``max`` cover the full (zero-filled) accessor, in the
            stored component type. Accessors with the same indices (a split shape's ``_pos`` and
            ``_neg`` targets) share one indices buffer view.
        """
        indices = np.asarray(indices)
        values = np.ascontiguousarray(values, dtype=np.float32)
        if quantize:
            stored: np.ndarray = np.round(np.clip(values, -1.0, 1.0).astype(np.float64) * 32767.0).astype(np.int16)
        else:
            stored = values
        idx_dtype = np.uint16 if count <= 0xFFFF else np.uint32
        idx_bytes = indices.astype(idx_dtype).tobytes()
        key = hashlib.sha256(idx_bytes).digest()
        if key not in self._index_views:
            self._index_views[key] = self.buffer_view(idx_bytes)
        idx_view = self._index_views[key]
        val_view = self.buffer_view(np.ascontiguousarray(stored).tobytes())
        full_min = stored.min(axis=0)
        full_max = stored.max(axis=0)
        if len(indices) < count:  # untouched vertices are zero
            full_min = np.minimum(full_min, 0)
            full_max = np.maximum(full_max, 0)
        acc: dict[str, Any] = {
            "componentType": _COMPONENT_TYPES[stored.dtype],
            "count": int(count),
            "type": "VEC3",
            "min": [int(x) for x in full_min] if quantize else [float(x) for x in full_min.astype(np.float32)],
            "max": [int(x) for x in full_max] if quantize else [float(x) for x in full_max.astype(np.float32)],
            "sparse": {
                "count": int(len(indices)),
                "indices": {"bufferView": idx_view, "componentType": _COMPONENT_TYPES[np.dtype(idx_dtype)]},
                "values": {"bufferView": val_view},
            },
        }
        if quantize:
            acc["normalized"] = True
        return self._append("accessors", acc)

    def to_bytes(self) -> bytes:
        """The complete GLB file: 12-byte header, JSON chunk (space padded), BIN chunk (zero padded)."""
        binary = b"".join(self._chunks)
        binary += b"\x00" * _pad4(len(binary))
        doc = dict(self.gltf)
        doc["buffers"] = [{"byteLength": len(binary)}]
        text = json.dumps(doc, separators=(",", ":"), sort_keys=False).encode("utf-8")
        text += b" " * _pad4(len(text))
        total = 12 + 8 + len(text) + 8 + len(binary)
        out = bytearray(struct.pack("<III", GLB_MAGIC, 2, total))
        out += struct.pack("<II", len(text), CHUNK_JSON) + text
        out += struct.pack("<II", len(binary), CHUNK_BIN) + binary
        return bytes(out)

    def write(self, path: Path) -> Path:
        """Write the GLB to ``path`` atomically (temporary file in the same folder, then rename)."""
        return atomic_write_bytes(path, self.to_bytes())


def _bounds(array: np.ndarray) -> dict[str, list[float] | list[int]]:
    flat = array.reshape(array.shape[0], -1)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    if np.issubdtype(array.dtype, np.floating):
        return {"min": [float(x) for x in lo], "max": [float(x) for x in hi]}
    return {"min": [int(x) for x in lo], "max": [int(x) for x in hi]}
