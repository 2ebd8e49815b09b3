"""Render exported USD assets from the front in Blender, as an artist first sees them after import.

Run with Blender's Python (bpy 5.0.1, `.venv-blender`, made by `bash .ci/setup_blender.sh`):

    .venv-blender/bin/python tools/blender_front.py OUT.png ASSET.usdc [ASSET.usdc ...] [--size 512] [--jaw RAD]

Each asset is imported with the USD importer (UsdPreviewSurface materials, skeleton, blend
shapes), framed on its head from the front (camera on +Z looking at the face; Blender's Z-up
world), lit by a key, a fill and a rim light, and rendered with Cycles on the CPU; the renders
are written side by side into OUT.png.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector


def _strip(meshes: list, normal_maps: bool, authored_normals: bool) -> None:
    """Diagnostics: drop the normal maps' links into the shaders, or the meshes' authored normals."""
    if not normal_maps:
        for mat in bpy.data.materials:
            if mat.node_tree is None:
                continue
            for link in list(mat.node_tree.links):
                if link.to_socket.name == "Normal":
                    mat.node_tree.links.remove(link)
    if not authored_normals:
        for obj in meshes:
            bpy.context.view_layer.objects.active = obj
            with bpy.context.temp_override(object=obj, active_object=obj):
                bpy.ops.mesh.customdata_custom_splitnormals_clear()


def _open_jaw(angle: float) -> None:
    """Rotate every armature's jaw bone by ``angle`` radians about its local X axis (pose mode)."""
    for arm in (o for o in bpy.context.scene.objects if o.type == "ARMATURE"):
        bone = arm.pose.bones.get("jaw")
        if bone is not None:
            bone.rotation_mode = "XYZ"
            bone.rotation_euler = (angle, 0.0, 0.0)


def _render_one(
    path: Path, size: int, samples: int, normal_maps: bool = True, authored_normals: bool = True, jaw: float = 0.0
) -> np.ndarray:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=str(path), import_usd_preview=True, import_skeletons=True)
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    _strip(meshes, normal_maps, authored_normals)
    if jaw:
        for obj in bpy.context.scene.objects:
            obj.animation_data_clear()
        _open_jaw(jaw)
    bpy.context.view_layer.update()
    corners = np.array([o.matrix_world @ Vector(c) for o in meshes for c in o.bound_box])
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    top = hi[2]
    head_height = min(0.26, hi[2] - lo[2])
    centre = Vector(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, top - 0.5 * head_height))
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "AgX"  # Blender's default: what an artist sees after import
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs[0].default_value = (0.35, 0.36, 0.4, 1.0)
    world.node_tree.nodes["Background"].inputs[1].default_value = 0.6
    scene.world = world
    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = 85.0
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    distance = 1.35 * head_height / (2 * math.tan(cam_data.angle / 2)) + 0.1
    cam.location = centre + Vector((0.0, -distance, 0.0))  # USD +Z (face) becomes Blender -Y
    cam.rotation_euler = (math.radians(90.0), 0.0, 0.0)
    scene.camera = cam
    lights = (("Key", 40.0, (-0.6, -1.0, 0.5)), ("Fill", 15.0, (0.8, -0.8, 0.1)), ("Rim", 30.0, (0.0, 1.0, 0.6)))
    for name, energy, offset in lights:
        light = bpy.data.lights.new(name, "AREA")
        light.energy = energy
        light.size = 0.5
        obj = bpy.data.objects.new(name, light)
        obj.location = centre + Vector(offset)
        direction = centre - obj.location
        obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
        scene.collection.objects.link(obj)
    out = Path(bpy.app.tempdir) / f"{path.stem}.png"
    scene.render.filepath = str(out)
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(out))
    pixels = np.array(image.pixels[:], dtype=np.float32).reshape(size, size, 4)[::-1, :, :3]
    return np.clip(np.round(pixels * 255), 0, 255).astype(np.uint8)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("assets", type=Path, nargs="+")
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--samples", type=int, default=32)
    parser.add_argument("--no-normal-map", action="store_true", help="Diagnostics: shade without the normal maps.")
    parser.add_argument(
        "--clear-normals", action="store_true", help="Diagnostics: drop the meshes' authored normals after import."
    )
    parser.add_argument("--jaw", type=float, default=0.0, help="Rotate the jaw bone by this many radians (pose mode).")
    args = parser.parse_args(argv)
    tiles = [
        _render_one(p.resolve(), args.size, args.samples, not args.no_normal_map, not args.clear_normals, args.jaw)
        for p in args.assets
    ]
    sheet = np.concatenate(tiles, axis=1)
    img = bpy.data.images.new("sheet", sheet.shape[1], sheet.shape[0])
    rgba = np.concatenate([sheet[::-1].astype(np.float32) / 255.0, np.ones((*sheet.shape[:2], 1), np.float32)], axis=2)
    img.pixels = rgba.reshape(-1)
    img.filepath_raw = str(args.out.resolve())
    img.file_format = "PNG"
    img.save()
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else sys.argv[1:]))
