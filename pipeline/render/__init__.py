"""Headless CPU rendering of heads: a vectorised numpy rasteriser, head framing, contact sheets.

No GPU, no OpenGL, no Blender: numpy and Pillow only.

Example::

    from pipeline.render import frame_head, render_mesh, save_png

    cam = frame_head(points, yaw_deg=30)
    save_png("thumb.png", render_mesh(points, faces, camera=cam, size=(256, 256)))
"""

from pipeline.render.camera import Camera, frame_head, view_direction
from pipeline.render.raster import (
    CLAY,
    DEFAULT_BACKGROUND,
    STUDIO_LIGHTING,
    Fragments,
    Light,
    Lighting,
    Raster,
    linear_to_srgb,
    rasterize,
    rasterize_fragments,
    render_mesh,
    sample_texture,
    srgb_to_linear,
    vertex_normals,
)
from pipeline.render.sheet import contact_sheet, save_png

__all__ = [
    "CLAY",
    "DEFAULT_BACKGROUND",
    "STUDIO_LIGHTING",
    "Camera",
    "Fragments",
    "Light",
    "Lighting",
    "Raster",
    "contact_sheet",
    "frame_head",
    "linear_to_srgb",
    "rasterize",
    "rasterize_fragments",
    "render_mesh",
    "sample_texture",
    "save_png",
    "srgb_to_linear",
    "vertex_normals",
    "view_direction",
]
