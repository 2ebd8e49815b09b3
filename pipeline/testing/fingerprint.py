"""Fingerprints of stage artifacts that ignore float noise but not real changes (the stage-version test).

A stage's cache key holds its ``version``; when its output bytes change, the version must change
too, or old ``OUT/.cache`` entries would be reused. Byte hashes differ between CPUs by the last
bits of a float, so the golden test (`tests/test_stage_versions.py`) compares these instead:

- stored arrays (``*.json`` + ``*.bin``, `pipeline.runner.asset_io`): name, dtype, shape, the
  mean absolute value to 4 significant digits and the mean relative to it to 1e-4;
- JSON facts: every key, numbers to 4 significant digits, hex digests as a placeholder;
- PNG textures: size, channels and the mean of each channel to 0.5 of 255;
- USD layers: every prim's path and type and its authored attribute names with array lengths;
- glb files: the JSON chunk's structure (its keys, accessor counts and types), no buffer bytes.
"""

from __future__ import annotations

import hashlib
import json
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np


def _number(x: float) -> str:
    return f"{x:.4g}"


HEX_HASH = re.compile(r"[0-9a-f]{16,64}")


def _round_json(value: Any) -> Any:
    if isinstance(value, str) and HEX_HASH.fullmatch(value):
        return "<hash>"  # digests of inputs (the model file, the codes) are not this stage's output
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int | float):
        return _number(float(value))
    if isinstance(value, dict):
        return {str(k): _round_json(v) for k, v in sorted(value.items())}
    if isinstance(value, list | tuple):
        return [_round_json(v) for v in value]
    return repr(type(value))


def _array(name: str, a: np.ndarray) -> list[Any]:
    out: list[Any] = [name, a.dtype.str, list(a.shape)]
    if a.size and a.dtype.kind in "fiub":
        x = a.astype(np.float64)
        scale = float(np.abs(x).mean())
        out += [_number(scale), round(float(x.mean()) / scale * 1e4) if scale > 0 else 0]
    return out


def _png(path: Path) -> list[Any]:
    from PIL import Image

    with Image.open(path) as image:
        pixels = np.asarray(image.convert("RGBA" if "A" in image.getbands() else "RGB"), np.float64)
    return [list(pixels.shape), [round(float(m) * 2) for m in pixels.reshape(-1, pixels.shape[-1]).mean(axis=0)]]


def _usd(path: Path) -> list[Any]:
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    rows = []
    for prim in stage.TraverseAll():
        attrs = []
        for attr in prim.GetAuthoredAttributes():
            value = attr.Get()
            length = len(value) if hasattr(value, "__len__") and not isinstance(value, str) else None
            attrs.append([attr.GetName(), length])
        rows.append([str(prim.GetPath()), str(prim.GetTypeName()), sorted(attrs, key=str)])
    return rows


def _structure(value: Any) -> Any:
    if isinstance(value, dict):
        keep = ("count", "type", "componentType", "mode", "name")
        return {k: (v if k in keep else _structure(v)) for k, v in sorted(value.items())}
    if isinstance(value, list):
        return [_structure(v) for v in value]
    return type(value).__name__


def _glb(path: Path) -> Any:
    data = path.read_bytes()
    length = struct.unpack_from("<I", data, 12)[0]
    return _structure(json.loads(data[20 : 20 + length]))


def file_fingerprint(path: Path, root: Path) -> list[Any]:
    """The noise-free description of one artifact file (see the module docstring)."""
    from pipeline.runner.asset_io import load_arrays

    rel = path.relative_to(root).as_posix()
    suffix = path.suffix.lower()
    if suffix == ".bin" and path.with_suffix(".json").is_file():
        arrays, facts = load_arrays(path.parent, path.stem)
        return [rel, [_array(k, v) for k, v in sorted(arrays.items())], _round_json(facts)]
    if suffix == ".json":
        if path.with_suffix(".bin").is_file():
            return [rel]  # described with its .bin
        return [rel, _round_json(json.loads(path.read_text(encoding="utf-8")))]
    if suffix == ".png":
        return [rel, _png(path)]
    if suffix in (".usd", ".usda", ".usdc"):
        return [rel, _usd(path)]
    if suffix == ".glb":
        return [rel, _glb(path)]
    return [rel, _number(path.stat().st_size)]


def artifact_fingerprint(folder: Path, facts: Any = None) -> str:
    """sha256 (hex, 16) of every file under an artifact folder, described by `file_fingerprint`, and its facts."""
    folder = Path(folder)
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    doc = [[file_fingerprint(p, folder) for p in files], _round_json(facts)]
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]
