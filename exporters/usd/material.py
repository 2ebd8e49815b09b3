"""The UsdPreviewSurface skin material: albedo (sRGB) and tangent-space normal map (raw, 2·x − 1).

Textures clamp at the atlas border (``wrapS``/``wrapT`` = ``clamp``), as the glTF sampler does
(``CLAMP_TO_EDGE``, `exporters.gltf`), so both files sample the same texels.
"""

from __future__ import annotations

from pxr import Gf, Sdf, Usd, UsdShade

# PNG normal maps are 8/16-bit unsigned: map [0, 1] to [-1, 1] (UsdPreviewSurface convention).
NORMAL_SCALE = Gf.Vec4f(2.0, 2.0, 2.0, 1.0)
NORMAL_BIAS = Gf.Vec4f(-1.0, -1.0, -1.0, 0.0)
WRAP = "clamp"
# on the Material: "texture", or "flat" when the map was left out (constant, or past export.normal_map_lods)
NORMAL_MAP_ATTR = "ganhead:normalMap"


def _texture(
    material: UsdShade.Material, name: str, file: str, color_space: str, st: UsdShade.Output
) -> UsdShade.Shader:
    tex = UsdShade.Shader.Define(material.GetPrim().GetStage(), material.GetPath().AppendChild(name))
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(WRAP)
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(WRAP)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st)
    return tex


def define_skin_material(
    stage: Usd.Stage, path: Sdf.Path, albedo: str | None, normal: str | None, flat_normal: bool = False
) -> UsdShade.Material:
    """Define the Material with a UsdPreviewSurface fed by the two textures.

    Args:
        stage: the stage (edit target may be a variant).
        path: prim path, e.g. ``/<AssetId>/Looks/Skin``.
        albedo: asset path of the albedo texture relative to the layer (``./textures/…``), or None.
        normal: asset path of the tangent-space normal map (OpenGL +Y, 8-bit PNG), or None.
        flat_normal: the LOD's normal map was constant and left out; ``ganhead:normalMap`` says
            ``flat`` (shade with the mesh normals) instead of ``texture``.

    Returns:
        the Material, with ``inputs:frame:stPrimvarName = "st"``.
    """
    material = UsdShade.Material.Define(stage, path)
    st_name = material.CreateInput("frame:stPrimvarName", Sdf.ValueTypeNames.String)
    st_name.Set("st")
    surface = UsdShade.Shader.Define(stage, path.AppendChild("PreviewSurface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")

    reader = UsdShade.Shader.Define(stage, path.AppendChild("stReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).ConnectToSource(st_name)
    st = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    if albedo is not None:
        tex = _texture(material, "albedoTex", albedo, "sRGB", st)
        rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    else:
        surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.8, 0.6, 0.5))
    if normal is not None:
        tex = _texture(material, "normalTex", normal, "raw", st)
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(NORMAL_SCALE)
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(NORMAL_BIAS)
        rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surface.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(rgb)
    if normal is not None or flat_normal:
        material.GetPrim().CreateAttribute(NORMAL_MAP_ATTR, Sdf.ValueTypeNames.Token, custom=True).Set(
            "texture" if normal is not None else "flat"
        )
    return material


def bind_material(prim: Usd.Prim, material: UsdShade.Material) -> None:
    """Apply MaterialBindingAPI to ``prim`` and bind ``material``."""
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)
