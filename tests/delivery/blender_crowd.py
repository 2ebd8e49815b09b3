"""Import a crowd scene (``OUT/crowd.usda``) into Blender (bpy) and report what a layout artist sees, as JSON.

Runs INSIDE the Blender venv's python (``.venv-blender/bin/python``); imports only bpy and the
standard library. Usage: ``.venv-blender/bin/python blender_crowd.py CROWD.usda``. The report (the
last stdout line, after ``BLENDER_CROWD_REPORT``): for every placement Blender made (an object
named after the placement prim, under ``Crowd``), its world translation (Blender's Z-up frame), how
it shows its avatar (a collection instance or children) and, per mesh it draws, the face count,
the shape-key count and whether an armature deforms it. Exit code 2 when the import fails.
"""

from __future__ import annotations

import json
import sys

import bpy

MARKER = "BLENDER_CROWD_REPORT "


def meshes_of(obj: bpy.types.Object) -> list[bpy.types.Object]:
    if obj.instance_type == "COLLECTION" and obj.instance_collection is not None:
        return [o for o in obj.instance_collection.all_objects if o.type == "MESH"]
    return [o for o in obj.children_recursive if o.type == "MESH"]


def main() -> int:
    path = sys.argv[1]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if "FINISHED" not in bpy.ops.wm.usd_import(filepath=path):
        return 2
    crowd = bpy.data.objects.get("Crowd")
    if crowd is None:
        return 2
    placements = {}
    for obj in crowd.children:
        meshes = []
        for mesh in meshes_of(obj):
            keys = mesh.data.shape_keys
            meshes.append(
                {
                    "name": mesh.name,
                    "faces": len(mesh.data.polygons),
                    "shape_keys": len(keys.key_blocks) if keys else 0,
                    "armature": any(m.type == "ARMATURE" and m.object is not None for m in mesh.modifiers),
                }
            )
        placements[obj.name] = {
            "translation": list(obj.matrix_world.translation),
            "instanced": obj.instance_type == "COLLECTION",
            "meshes": meshes,
        }
    print(MARKER + json.dumps({"placements": placements, "version": bpy.app.version_string}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
