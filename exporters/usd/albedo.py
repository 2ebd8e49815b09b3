"""Read back the albedo a delivered USD mesh is shaded with (previews, the crowd's parameters)."""

from __future__ import annotations

import io
from typing import Any

import numpy as np


def bound_albedo(prim: Any) -> np.ndarray | None:
    """(H, W, 3) uint8 of the sRGB ``UsdUVTexture`` in the material bound to ``prim``; None without one.

    Raises:
        FileNotFoundError: the material names an sRGB texture that does not resolve (its shader path).
    """
    from PIL import Image
    from pxr import Ar, Usd, UsdShade

    material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    if not material:
        return None
    for shader_prim in Usd.PrimRange(material.GetPrim()):
        shader = UsdShade.Shader(shader_prim)
        if not shader or shader.GetIdAttr().Get() != "UsdUVTexture":
            continue
        space = shader.GetInput("sourceColorSpace")
        file_input = shader.GetInput("file")
        if not (space and space.Get() == "sRGB" and file_input):
            continue
        resolved = file_input.Get().resolvedPath
        asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved)) if resolved else None
        if asset is None:
            raise FileNotFoundError(str(shader_prim.GetPath()))
        with Image.open(io.BytesIO(bytes(asset.GetBuffer()))) as img:
            return np.asarray(img.convert("RGB"), dtype=np.uint8)
    return None
