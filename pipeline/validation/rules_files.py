"""File rules: every texture a shader names resolves and opens as an image."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from pxr import Ar, Sdf, Usd, UsdShade

from pipeline.validation.context import UsdAsset
from pipeline.validation.issue import Issue
from pipeline.validation.rule_spec import AppliesTo, rule

TEXTURES_RESOLVE = "ganhead:TexturesResolve"


def _open_image(path: str) -> str | None:
    """None when OpenImageIO reads the whole image at ``path``, else why it could not."""
    try:
        import OpenImageIO as oiio
    except ImportError:  # pragma: no cover - a core dependency; say what to install
        return "OpenImageIO is not installed (pip install openimageio)"
    image = oiio.ImageInput.open(path)
    if image is None:
        return oiio.geterror() or "OpenImageIO cannot open it"
    try:
        spec = image.spec()
        if spec.width <= 0 or spec.height <= 0:
            return f"image is {spec.width}x{spec.height}"
        pixels = image.read_image(oiio.UINT8)
        if pixels is None:
            return image.geterror() or "pixels do not decode"
    finally:
        image.close()
    return None


def _open_packaged(resolved: str) -> str | None:
    """Like `_open_image` for a path inside a package (``file.usdz[textures/a.png]``)."""
    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    if asset is None:
        return "the package member cannot be read"
    data = bytes(memoryview(asset.GetBuffer()))
    suffix = Path(resolved.rstrip("]").rsplit("[", 1)[-1]).suffix
    fd, tmp = tempfile.mkstemp(suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        return _open_image(tmp)
    finally:
        os.unlink(tmp)


@rule(
    name=TEXTURES_RESOLVE,
    doc="Every UsdUVTexture inputs:file resolves (next to the layer or inside the usdz) and opens with OpenImageIO.",
    keywords={"usd", "shade", "files", "blender", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Shader",),
)
def check_textures_resolve(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    shader = UsdShade.Shader(prim)
    if shader.GetIdAttr().Get() != "UsdUVTexture":
        return []
    file_input = shader.GetInput("file")
    if not file_input:
        return [asset.issue(TEXTURES_RESOLVE, "MissingTexture", prim, "UsdUVTexture has no inputs:file")]
    value = file_input.Get()
    if not isinstance(value, Sdf.AssetPath) or not value.path:
        return [asset.issue(TEXTURES_RESOLVE, "MissingTexture", prim, "inputs:file is empty")]
    resolved = value.resolvedPath
    if not resolved:
        return [
            asset.issue(TEXTURES_RESOLVE, "MissingTexture", prim, f"texture {value.path!r} does not resolve to a file")
        ]
    why = _open_packaged(resolved) if resolved.endswith("]") and "[" in resolved else _open_image(resolved)
    if why is None:
        return []
    return [asset.issue(TEXTURES_RESOLVE, "UnreadableTexture", prim, f"texture {value.path!r} does not open: {why}")]
