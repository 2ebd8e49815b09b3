"""Writers of production files from an `AvatarAsset` (numpy + pxr + OpenImageIO; never torch).

- `exporters.usd`: UsdSkel + UsdPreviewSurface asset with a LOD variant set (``export_usd``).
- `exporters.textures`: texture copies and conversions through OpenImageIO.
"""
