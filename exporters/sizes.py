"""Bytes per LOD and format of a delivery, for the manifest (what a crowd costs to store and ship).

USD keeps every LOD in one file, so a LOD's USD share is measured as the bytes of the array
values authored inside its ``LOD`` variant (points, indices, normals, UVs, influences,
blendshape offsets and point indices, as stored, before the crate format's integer compression);
the rest of the file (skeleton, metadata, materials) is shared. glb and texture sizes are file
sizes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Sdf

LOD_VARIANT_SET = "LOD"


def _value_bytes(value: object) -> int:
    if value is None or isinstance(value, str | bytes | bool | int | float):
        return 0
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return 0
    return int(arr.nbytes) if arr.dtype != object else 0


def _prim_bytes(spec: Sdf.PrimSpec) -> int:
    total = 0
    for attr in spec.attributes:
        if attr.HasDefaultValue():
            total += _value_bytes(attr.default)
    for child in spec.nameChildren:
        total += _prim_bytes(child)
    return total


def usd_lod_bytes(path: Path) -> dict[str, int]:
    """LOD name → bytes of the array values authored in that variant of the file's default prim (in the
    payload layer when the file is an interface layer over one, `exporters.usd.payload`)."""
    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    if layer is None or not layer.defaultPrim:
        return {}
    root = layer.GetPrimAtPath(Sdf.Path.absoluteRootPath.AppendChild(layer.defaultPrim))
    if root is not None and LOD_VARIANT_SET not in root.variantSets and root.payloadList.prependedItems:
        target = Path(path).parent / root.payloadList.prependedItems[0].assetPath
        return usd_lod_bytes(target) if target.resolve() != Path(path).resolve() else {}
    if root is None or LOD_VARIANT_SET not in root.variantSets:
        return {}
    return {name: _prim_bytes(v.primSpec) for name, v in root.variantSets[LOD_VARIANT_SET].variants.items()}


def delivery_bytes(folder: Path) -> dict[str, int]:
    """Bytes of an avatar's delivered files by format: ``usd`` (.usd*), ``glb``, ``textures`` and ``total``."""
    folder = Path(folder)
    out = {"usd": 0, "glb": 0, "textures": 0}
    for file in sorted(folder.rglob("*")):
        if not file.is_file() or file.name.startswith("."):
            continue
        if file.parent.name == "textures":
            out["textures"] += file.stat().st_size
        elif file.suffix.lower() == ".glb":
            out["glb"] += file.stat().st_size
        elif file.suffix.lower().startswith(".usd"):
            out["usd"] += file.stat().st_size
    out["total"] = sum(out.values())
    return out
