"""A tiny GLB written by hand for the GLB rules: one skinned triangle, 5 FLAME joints, one morph target.

`glb_parts` returns the JSON document and the binary arrays so a test can break one thing, then
`pack` writes the container (4-byte aligned bufferViews, JSON and BIN chunks).
"""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np

JOINT_NAMES = ["root", "neck", "jaw", "left_eye", "right_eye"]
_COMPONENT = {np.dtype("<f4"): 5126, np.dtype("<u2"): 5123, np.dtype(np.uint8): 5121}
_TYPE = {1: "SCALAR", 3: "VEC3", 4: "VEC4", 16: "MAT4"}


def glb_arrays() -> dict[str, np.ndarray]:
    """Named arrays of the triangle (each becomes one accessor, in this order)."""
    return {
        "POSITION": np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], np.float32),
        "indices": np.array([0, 1, 2], np.uint16),
        "JOINTS_0": np.array([[2, 1, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]], np.uint8),
        "WEIGHTS_0": np.array([[0.5, 0.5, 0, 0], [1, 0, 0, 0], [0.75, 0.25, 0, 0]], np.float32),
        "target0": np.array([[0, 0.01, 0], [0, 0, 0], [0, 0, 0]], np.float32),
        "ibm": np.tile(np.eye(4, dtype=np.float32).reshape(1, 16), (5, 1)),
        "times": np.array([0.0, 0.5, 1.0], np.float32),
        "morph_weights": np.array([0.0, 0.6, 1.0], np.float32),
    }


def glb_json(arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    """The glTF document for `glb_arrays` (accessor i = i-th array)."""
    order = list(arrays)
    acc = {name: i for i, name in enumerate(order)}
    return {
        "asset": {"version": "2.0", "generator": "tests", "extras": {"ganhead": {"blendshapeWeightMode": "split"}}},
        "scene": 0,
        "scenes": [{"nodes": [0, 5]}],
        "nodes": [
            {"name": "root", "children": [1]},
            {"name": "neck", "children": [2, 3, 4]},
            {"name": "jaw"},
            {"name": "left_eye"},
            {"name": "right_eye"},
            {"name": "Head", "mesh": 0, "skin": 0},
        ],
        "skins": [{"joints": [0, 1, 2, 3, 4], "inverseBindMatrices": acc["ibm"]}],
        "meshes": [
            {
                "name": "Head",
                "primitives": [
                    {
                        "attributes": {
                            "POSITION": acc["POSITION"],
                            "JOINTS_0": acc["JOINTS_0"],
                            "WEIGHTS_0": acc["WEIGHTS_0"],
                        },
                        "indices": acc["indices"],
                        "targets": [{"POSITION": acc["target0"]}],
                    }
                ],
                "weights": [0.0],
                "extras": {"targetNames": ["exp_00_pos"]},
            }
        ],
        "animations": [
            {
                "name": "Anim",
                "samplers": [{"input": acc["times"], "output": acc["morph_weights"], "interpolation": "LINEAR"}],
                "channels": [{"sampler": 0, "target": {"node": 5, "path": "weights"}}],
            }
        ],
    }


def pack(doc: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    """A GLB container: ``doc`` with accessors/bufferViews/buffers added for ``arrays``."""
    doc = json.loads(json.dumps(doc))
    blob = bytearray()
    views, accessors = [], []
    for i, arr in enumerate(arrays.values()):
        while len(blob) % 4:
            blob.append(0)
        data = np.ascontiguousarray(arr)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": data.nbytes})
        blob += data.tobytes()
        ncomp = 1 if data.ndim == 1 else data.shape[1]
        accessor = {"bufferView": i, "componentType": _COMPONENT[data.dtype], "count": len(data), "type": _TYPE[ncomp]}
        accessors.append(accessor)
    while len(blob) % 4:
        blob.append(0)
    doc.setdefault("accessors", accessors)
    doc.setdefault("bufferViews", views)
    doc.setdefault("buffers", [{"byteLength": len(blob)}])
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    length = 12 + 8 + len(text) + 8 + len(blob)
    return (
        struct.pack("<III", 0x46546C67, 2, length)
        + struct.pack("<II", len(text), 0x4E4F534A)
        + text
        + struct.pack("<II", len(blob), 0x004E4942)
        + bytes(blob)
    )


def glb_bytes() -> bytes:
    """The clean GLB."""
    arrays = glb_arrays()
    return pack(glb_json(arrays), arrays)
