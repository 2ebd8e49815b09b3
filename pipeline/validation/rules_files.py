"""File rules: every texture a shader names resolves, stays inside the asset, is no larger than the
limits (read from the header, before any pixel is decoded) and opens as an image."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from pxr import Ar, Sdf, Usd, UsdShade

from pipeline.validation.context import UsdAsset
from pipeline.validation.issue import Issue
from pipeline.validation.rule_spec import AppliesTo, rule

TEXTURES_RESOLVE = "ganhead:TexturesResolve"


def _open_image(path: str, max_side: int = 16384, max_pixels: int = 8192 * 8192) -> str | None:
    """None when OpenImageIO reads the whole image at ``path``, else why it could not.

    The size is read from the header first: an image wider or taller than ``max_side`` or with more
    than ``max_pixels`` pixels is refused without decoding it.
    """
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
        if max(spec.width, spec.height) > max_side or spec.width * spec.height * max(spec.depth, 1) > max_pixels:
            return (
                f"TextureTooLarge: the header declares {spec.width}x{spec.height}, over the limit of "
                f"{max_side} per side and {max_pixels} pixels; not decoded"
            )
        pixels = image.read_image(oiio.UINT8)
        if pixels is None:
            return image.geterror() or "pixels do not decode"
    finally:
        image.close()
    return None


def _open_packaged(resolved: str, max_side: int, max_pixels: int) -> str | None:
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
        return _open_image(tmp, max_side, max_pixels)
    finally:
        os.unlink(tmp)


def _open_cached(asset: UsdAsset, resolved: str, limits: tuple[int, int]) -> str | None:
    """`_open_image` (or `_open_packaged`) of ``resolved``, decoded once per file and asset."""
    packaged = resolved.endswith("]") and "[" in resolved
    try:
        st = os.stat(resolved.rsplit("[", 1)[0] if packaged else resolved)
        key: tuple | None = ("texture", resolved, st.st_size, st.st_mtime_ns, limits)
    except OSError:
        key = None  # let the opener say why
    if key is not None and key in asset.file_checks:
        return asset.file_checks[key]
    why = _open_packaged(resolved, *limits) if packaged else _open_image(resolved, *limits)
    if key is not None:
        asset.file_checks[key] = why
    return why


def _refused(asset: UsdAsset, attr: Usd.Attribute, authored: str) -> str | None:
    """Why the texture may not be opened (outside the asset's folder, not a regular file), else None."""
    from pipeline.validation.references import check_target

    stack = attr.GetPropertyStack(Usd.TimeCode.Default())
    layer = stack[0].layer if stack else None
    if layer is None or layer.anonymous or not layer.realPath or "[" in layer.identifier:
        return None  # an in-memory stage, or a package member: nothing on disk to leave
    roots = [os.path.realpath(asset.path.parent)] + [os.path.realpath(p) for p in asset.options.search_paths]
    bad = check_target(authored, os.path.dirname(layer.realPath), roots)
    return None if bad is None else bad[1]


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
    refused = _refused(asset, file_input.GetAttr(), value.path)
    if refused is not None:
        return [asset.issue(TEXTURES_RESOLVE, "RefusedTexture", prim, f"texture {value.path!r} not opened: {refused}")]
    resolved = value.resolvedPath
    if not resolved:
        return [
            asset.issue(TEXTURES_RESOLVE, "MissingTexture", prim, f"texture {value.path!r} does not resolve to a file")
        ]
    limits = (asset.options.max_texture_side, asset.options.max_texture_pixels)
    why = _open_cached(asset, resolved, limits)
    if why is None:
        return []
    if why.startswith("TextureTooLarge: "):
        return [asset.issue(TEXTURES_RESOLVE, "TextureTooLarge", prim, f"texture {value.path!r}: {why[17:]}")]
    return [asset.issue(TEXTURES_RESOLVE, "UnreadableTexture", prim, f"texture {value.path!r} does not open: {why}")]
