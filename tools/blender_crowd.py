"""Render a run's crowd scene (``OUT/crowd.usda``) in Blender with Cycles, as a layout artist opens it.

Run with Blender's Python (bpy 5.0.1, `.venv-blender`, made by `bash .ci/setup_blender.sh`):

    .venv-blender/bin/python tools/blender_crowd.py OUT/crowd.usda OUT.png [--width 1280] [--height 720]

The crowd is imported with Blender's USD importer (payloads loaded, instanceable avatars as
collection instances, each placement's LOD variant as authored), seen from in front and above
the first row (Blender's Z-up world: the faces look towards -Y), lit by a key, a fill and a rim
light, and rendered with Cycles on the CPU.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector


def _world_corners() -> np.ndarray:
    """(N, 3) world-space bounding-box corners of every mesh drawn, instances included."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    corners = []
    for inst in depsgraph.object_instances:
        if inst.object.type == "MESH":
            corners += [inst.matrix_world @ Vector(c) for c in inst.object.bound_box]
    return np.array(corners)


def render_crowd(crowd: Path, out: Path, width: int, height: int, samples: int) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=str(crowd), import_usd_preview=True, import_skeletons=True)
    bpy.context.view_layer.update()
    corners = _world_corners()
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    centre = Vector(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2))
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.view_settings.view_transform = "Standard"  # the albedo's colours as authored
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs[0].default_value = (0.35, 0.36, 0.4, 1.0)
    world.node_tree.nodes["Background"].inputs[1].default_value = 0.6
    scene.world = world
    bpy.ops.mesh.primitive_plane_add(size=40.0, location=(centre.x, centre.y, lo[2] - 0.01))  # a grey floor
    floor = bpy.data.materials.new("Floor")
    floor.use_nodes = True
    floor.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.18, 0.18, 0.2, 1.0)
    floor.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.8
    bpy.context.active_object.data.materials.append(floor)
    cam_data = bpy.data.cameras.new("Camera")
    cam_data.lens = 50.0
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    pitch = math.radians(18.0)  # looking down a little, so the rows behind show over the first
    span = max(hi[0] - lo[0], (hi[2] - lo[2]) * width / height)
    distance = 1.15 * span / (2 * math.tan(cam_data.angle_x / 2)) + (hi[1] - lo[1]) / 2
    cam.location = centre + Vector((0.0, -distance * math.cos(pitch), distance * math.sin(pitch)))
    cam.rotation_euler = (math.radians(90.0) - pitch, 0.0, 0.0)
    scene.camera = cam
    size = float(max(hi - lo))
    lights = (("Key", 30.0, (-0.6, -1.0, 0.8)), ("Fill", 10.0, (0.9, -0.8, 0.3)), ("Rim", 20.0, (0.0, 1.0, 0.9)))
    for name, energy, offset in lights:
        light = bpy.data.lights.new(name, "AREA")
        light.energy = energy * (1.5 * size) ** 2  # the same irradiance whatever the crowd's size
        light.size = size
        obj = bpy.data.objects.new(name, light)
        scene.collection.objects.link(obj)
        obj.location = centre + Vector(offset) * size * 1.5
        direction = centre - obj.location
        obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.render.filepath = str(out)
    bpy.ops.render.render(write_still=True)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("crowd", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--samples", type=int, default=48)
    args = parser.parse_args(argv)
    render_crowd(args.crowd.resolve(), args.out.resolve(), args.width, args.height, args.samples)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
