"""A minimal, strict reader of glTF 2.0 binary containers (``.glb``) for the validator.

Parses the 12-byte header, the JSON chunk and the optional BIN chunk, and reads accessors as
numpy arrays with their bounds checked. It does not decode images or follow external URIs.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MAGIC = 0x46546C67  # b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
COMPONENT_DTYPES: dict[int, np.dtype] = {
    5120: np.dtype(np.int8),
    5121: np.dtype(np.uint8),
    5122: np.dtype("<i2"),
    5123: np.dtype("<u2"),
    5125: np.dtype("<u4"),
    5126: np.dtype("<f4"),
}
TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
# top-level glTF arrays whose items must be JSON objects
OBJECT_ARRAYS = (
    "accessors", "animations", "buffers", "bufferViews", "cameras", "images", "materials", "meshes",
    "nodes", "samplers", "scenes", "skins", "textures",
)  # fmt: skip
MAX_JSON_DEPTH = 64
# an accessor without a bufferView is zeros (plus sparse values): it may claim no more bytes than this
MIN_IMPLICIT_BYTES = 1 << 20


def as_int(value: object, what: str, minimum: int = 0) -> int:
    """A JSON integer field (not a bool, a float or a string) no smaller than ``minimum``.

    Raises:
        GlbError: ``BadJson`` naming ``what``.
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise GlbError("BadJson", f"{what} is {str(value)[:40]!r}, expected an integer >= {minimum}")
    return value


class GlbError(Exception):
    """The file is not a well-formed GLB. ``error`` is the issue's ErrorName."""

    def __init__(self, error: str, message: str) -> None:
        super().__init__(message)
        self.error = error
        self.message = message


@dataclass
class Glb:
    """A parsed GLB.

    Attributes:
        json: the glTF JSON document.
        bin: the BIN chunk's bytes (empty when there is none).
    """

    json: dict[str, Any]
    bin: bytes

    def list(self, key: str) -> list[dict[str, Any]]:
        """The top-level array ``key`` (``[]`` when absent)."""
        value = self.json.get(key, [])
        return value if isinstance(value, list) else []

    def accessor_span(self, index: int) -> tuple[int, int, int]:
        """``(start, stride, element_bytes)`` in the BIN buffer for accessor ``index``.

        Raises:
            GlbError: ``BadReference`` or ``OutOfBounds`` naming the accessor.
        """
        accessors = self.list("accessors")
        if not 0 <= index < len(accessors):
            raise GlbError("BadReference", f"accessor {index} does not exist ({len(accessors)} accessors)")
        acc = accessors[index]
        dtype = COMPONENT_DTYPES.get(acc.get("componentType"))
        ncomp = TYPE_SIZES.get(acc.get("type"))
        if dtype is None or ncomp is None:
            raise GlbError(
                "BadReference",
                f"accessor {index}: componentType {acc.get('componentType')} / type {acc.get('type')!r} "
                "is not a glTF 2.0 accessor format",
            )
        count = acc.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise GlbError("BadReference", f"accessor {index}: count must be a non-negative integer")
        element = dtype.itemsize * ncomp
        if "bufferView" not in acc:
            allowed = max(len(self.bin), MIN_IMPLICIT_BYTES)
            if count * element > allowed:
                raise GlbError(
                    "OutOfBounds",
                    f"accessor {index}: claims {count} x {element} bytes without a bufferView, more than the "
                    f"{allowed} bytes the file's data could justify",
                )
            return (-1, element, element)
        views = self.list("bufferViews")
        vi = acc["bufferView"]
        if not isinstance(vi, int) or not 0 <= vi < len(views):
            raise GlbError("BadReference", f"accessor {index}: bufferView {vi} does not exist")
        view = views[vi]
        buffers = self.list("buffers")
        bi = view.get("buffer", -1)
        if not isinstance(bi, int) or not 0 <= bi < len(buffers):
            raise GlbError("BadReference", f"bufferView {vi}: buffer {bi} does not exist")
        if bi != 0 or "uri" in buffers[bi]:
            raise GlbError("ExternalBuffer", f"bufferView {vi}: only the GLB's own BIN buffer can be checked")
        view_off = as_int(view.get("byteOffset", 0), f"bufferViews[{vi}].byteOffset")
        view_len = as_int(view.get("byteLength", 0), f"bufferViews[{vi}].byteLength")
        if view_off < 0 or view_len < 0 or view_off + view_len > len(self.bin):
            raise GlbError(
                "OutOfBounds",
                f"bufferView {vi}: bytes {view_off}..{view_off + view_len} exceed the BIN chunk "
                f"({len(self.bin)} bytes)",
            )
        stride = as_int(view.get("byteStride", element), f"bufferViews[{vi}].byteStride", 1)
        acc_off = as_int(acc.get("byteOffset", 0), f"accessors[{index}].byteOffset")
        needed = 0 if count == 0 else acc_off + stride * (count - 1) + element
        if acc_off < 0 or stride < element or needed > view_len:
            raise GlbError(
                "OutOfBounds",
                f"accessor {index}: {count} x {element} bytes (stride {stride}, offset {acc_off}) "
                f"exceed bufferView {vi} ({view_len} bytes)",
            )
        return (view_off + acc_off, stride, element)

    def read_accessor(self, index: int) -> np.ndarray:
        """Accessor ``index`` as a (count, ncomp) array of its component dtype (normalised ints stay ints).

        Raises:
            GlbError: when the accessor is malformed or out of bounds.
        """
        start, stride, element = self.accessor_span(index)
        acc = self.list("accessors")[index]
        dtype = COMPONENT_DTYPES[acc["componentType"]]
        ncomp = TYPE_SIZES[acc["type"]]
        count = acc["count"]
        if start < 0:
            data = np.zeros((count, ncomp), dtype)
        else:
            raw = np.frombuffer(self.bin, np.uint8, count=stride * (count - 1) + element if count else 0, offset=start)
            if count:
                rows = np.lib.stride_tricks.as_strided(raw, shape=(count, element), strides=(stride, 1))
                data = np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)
            else:
                data = np.zeros((0, ncomp), dtype)
        if "sparse" in acc:
            data = data.copy()
            sparse = acc["sparse"]
            if not isinstance(sparse, dict):
                raise GlbError("BadJson", f"accessor {index}: sparse is not an object")
            n = as_int(sparse.get("count", 0), f"accessors[{index}].sparse.count")
            idx = self._read_sparse(sparse.get("indices", {}), n, 1, index).ravel().astype(np.int64)
            vals = self._read_sparse(sparse.get("values", {}), n, ncomp, index, dtype)
            if idx.size and (idx.min() < 0 or idx.max() >= count):
                raise GlbError("OutOfBounds", f"accessor {index}: sparse index outside 0..{count - 1}")
            data[idx] = vals
        return data

    def _read_sparse(
        self, part: dict[str, Any], n: int, ncomp: int, index: int, dtype: np.dtype | None = None
    ) -> np.ndarray:
        if not isinstance(part, dict):
            raise GlbError("BadReference", f"accessor {index}: malformed sparse block")
        dtype = dtype if dtype is not None else COMPONENT_DTYPES.get(part.get("componentType"))
        views = self.list("bufferViews")
        vi = part.get("bufferView")
        if dtype is None or not isinstance(vi, int) or not 0 <= vi < len(views):
            raise GlbError("BadReference", f"accessor {index}: malformed sparse block")
        view = views[vi]
        view_off = as_int(view.get("byteOffset", 0), f"bufferViews[{vi}].byteOffset")
        view_len = as_int(view.get("byteLength", 0), f"bufferViews[{vi}].byteLength")
        off = view_off + as_int(part.get("byteOffset", 0), f"accessors[{index}].sparse byteOffset")
        size = n * ncomp * dtype.itemsize
        if off + size > len(self.bin) or off + size > view_off + view_len:
            raise GlbError("OutOfBounds", f"accessor {index}: sparse block exceeds its bufferView")
        return np.frombuffer(self.bin, dtype, count=n * ncomp, offset=off).reshape(n, ncomp)


def parse_glb(data: bytes) -> Glb:
    """Parse GLB bytes.

    Args:
        data: the whole file.

    Returns:
        The parsed `Glb`.

    Raises:
        GlbError: ``BadHeader``, ``LengthMismatch``, ``BadChunk`` or ``BadJson`` with a message.
    """
    if len(data) < 12:
        raise GlbError("BadHeader", f"{len(data)} bytes is too short for the 12-byte GLB header")
    magic, version, length = struct.unpack_from("<III", data, 0)
    if magic != MAGIC:
        raise GlbError("BadHeader", f"magic is {data[:4]!r}, expected b'glTF'")
    if version != 2:
        raise GlbError("BadHeader", f"container version {version}, expected 2")
    if length != len(data):
        raise GlbError("LengthMismatch", f"header says {length} bytes, the file has {len(data)}")
    offset = 12
    chunks: list[tuple[int, bytes]] = []
    while offset < length:
        if offset + 8 > length:
            raise GlbError("BadChunk", f"truncated chunk header at byte {offset}")
        clen, ctype = struct.unpack_from("<II", data, offset)
        if offset + 8 + clen > length:
            raise GlbError("BadChunk", f"chunk at byte {offset} claims {clen} bytes past the end of the file")
        if clen % 4:
            raise GlbError("BadChunk", f"chunk at byte {offset} has length {clen}, not a multiple of 4")
        chunks.append((ctype, data[offset + 8 : offset + 8 + clen]))
        offset += 8 + clen
    if not chunks or chunks[0][0] != CHUNK_JSON:
        raise GlbError("BadChunk", "the first chunk must be the JSON chunk")
    text = chunks[0][1].decode("utf-8", errors="replace").rstrip(" \x00")
    if _bracket_depth(text) > MAX_JSON_DEPTH:
        raise GlbError("BadJson", f"JSON chunk is nested deeper than {MAX_JSON_DEPTH} levels")
    try:
        doc = json.loads(chunks[0][1].decode("utf-8").rstrip(" \x00"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise GlbError("BadJson", f"JSON chunk does not parse: {err}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("asset"), dict) or "version" not in doc["asset"]:
        raise GlbError("BadJson", "JSON chunk lacks the required asset.version")
    if not str(doc["asset"]["version"]).startswith("2."):
        raise GlbError("BadJson", f"asset.version is {doc['asset']['version']!r}, expected 2.x")
    for key in OBJECT_ARRAYS:
        items = doc.get(key, [])
        if not isinstance(items, list):
            raise GlbError("BadJson", f"{key} is {type(items).__name__}, expected an array")
        for i, item in enumerate(items):
            if not isinstance(item, dict):
                raise GlbError("BadJson", f"{key}[{i}] is {type(item).__name__}, expected an object")
    _check_numbers(doc)
    check_shapes(doc)
    if not isinstance(doc["asset"].get("extras", {}), dict):
        doc["asset"]["extras"] = {}  # any JSON value is valid glTF there; the rules read only objects
    binary = b""
    if len(chunks) > 1:
        if chunks[1][0] != CHUNK_BIN:
            raise GlbError("BadChunk", "the second chunk must be the BIN chunk")
        binary = chunks[1][1]
    buffers = doc.get("buffers", [])
    if buffers and "uri" not in buffers[0]:
        declared = as_int(buffers[0].get("byteLength", 0), "buffers[0].byteLength")
        if declared > len(binary):
            raise GlbError("BadChunk", f"buffer 0 declares {declared} bytes, the BIN chunk has {len(binary)}")
    return Glb(doc, binary)


_INT, _STR, _OBJ, _LIST, _NUM = "integer", "string", "object", "array", "number"
# the fields ganhead's GLB rules read, with their glTF 2.0 types ("ints": an array of integers)
_FIELDS: dict[str, dict[str, str]] = {
    "accessors": {"bufferView": _INT, "byteOffset": _INT, "componentType": _INT, "count": _INT, "type": _STR,
                  "sparse": _OBJ, "min": _LIST, "max": _LIST},
    "bufferViews": {"buffer": _INT, "byteOffset": _INT, "byteLength": _INT, "byteStride": _INT},
    "buffers": {"byteLength": _INT, "uri": _STR},
    "meshes": {"primitives": _LIST, "weights": _LIST},
    "nodes": {"mesh": _INT, "skin": _INT, "children": "ints", "name": _STR},
    "skins": {"joints": "ints", "inverseBindMatrices": _INT, "skeleton": _INT},
    "animations": {"channels": _LIST, "samplers": _LIST},
}  # fmt: skip
_NESTED: dict[tuple[str, str], dict[str, str]] = {
    ("meshes", "primitives"): {"attributes": _OBJ, "indices": _INT, "targets": _LIST, "material": _INT, "mode": _INT},
    ("animations", "channels"): {"sampler": _INT, "target": _OBJ},
    ("animations", "samplers"): {"input": _INT, "output": _INT, "interpolation": _STR},
}  # fmt: skip


def _is(value: object, kind: str) -> bool:
    if kind == _INT:
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == _NUM:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == "ints":
        return isinstance(value, list) and all(_is(v, _INT) for v in value)
    return isinstance(value, {_STR: str, _OBJ: dict, _LIST: list}[kind])


def _check_fields(where: str, obj: dict, fields: dict[str, str]) -> None:
    for key, kind in fields.items():
        if key in obj and not _is(obj[key], kind):
            raise GlbError("BadJson", f"{where}.{key} is {type(obj[key]).__name__}, expected {kind}")


def check_shapes(doc: dict) -> None:
    """Raise ``GlbError('BadJson')`` when a field the rules read has the wrong JSON type."""
    for key, fields in _FIELDS.items():
        for i, item in enumerate(doc.get(key, [])):
            where = f"{key}[{i}]"
            _check_fields(where, item, fields)
            for (outer, inner), nested in _NESTED.items():
                if outer != key:
                    continue
                for j, sub in enumerate(item.get(inner, [])):
                    if not isinstance(sub, dict):
                        raise GlbError("BadJson", f"{where}.{inner}[{j}] is {type(sub).__name__}, expected object")
                    _check_fields(f"{where}.{inner}[{j}]", sub, nested)
                    for name, maps in (("attributes", sub.get("attributes")), ("targets", sub.get("targets"))):
                        for m in maps if isinstance(maps, list) else [maps] if maps is not None else []:
                            if not isinstance(m, dict) or not all(_is(v, _INT) for v in m.values()):
                                raise GlbError(
                                    "BadJson", f"{where}.{inner}[{j}].{name} must map names to accessor indices"
                                )
            if key == "accessors" and "sparse" in item:
                sparse = item["sparse"]
                _check_fields(f"{where}.sparse", sparse, {"count": _INT, "indices": _OBJ, "values": _OBJ})
                for part in ("indices", "values"):
                    if isinstance(sparse.get(part), dict):
                        fields_ = {"bufferView": _INT, "byteOffset": _INT, "componentType": _INT}
                        _check_fields(f"{where}.sparse.{part}", sparse[part], fields_)
            if key == "meshes" and "weights" in item and not all(_is(w, _NUM) for w in item["weights"]):
                raise GlbError("BadJson", f"{where}.weights must be numbers")


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def _bracket_depth(text: str) -> int:
    """The deepest nesting of [ and { outside strings (cheap, before the parser recurses)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > MAX_JSON_DEPTH:
                    return deepest
        elif ch in "]}":
            depth -= 1
    return deepest


def _check_numbers(doc: object) -> None:
    """Refuse non-finite numbers (``1e400`` parses as inf) anywhere in the document."""
    import math

    stack = [doc]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
        elif isinstance(item, float) and not math.isfinite(item):
            raise GlbError("BadJson", "the JSON holds a number too large for a double (such as 1e400)")


def read_glb(path: Path) -> Glb:
    """Read and parse ``path`` (see `parse_glb`); an unreadable file is ``GlbError('Unreadable')``."""
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise GlbError("Unreadable", f"cannot read: {err.strerror}") from None
    return parse_glb(data)
