"""Import a USD (or glTF) avatar into Blender (bpy) and report what an artist would see, as JSON.

Runs INSIDE the Blender venv's python (``.venv-blender/bin/python``, made by
``.ci/setup_blender.sh``), not in the project's environment: it imports only bpy, numpy and the
standard library. Usage::

    .venv-blender/bin/python tests/exporters/blender_check.py ASSET.usd|ASSET.glb [--report FILE] [--jaw-angle RAD]
        [--frames 0,5,...]

The report (written to FILE, and printed as the last stdout line after ``BLENDER_CHECK_REPORT``):
bones (name, parent), the mesh's vertex groups, shape keys with their slider ranges, the
material's image textures (file, colour space, where they connect, whether pixels loaded), the
animation frame range and actions when the file is animated, and a jaw test: the displacement
of the evaluated mesh (metres, Blender world frame) when the jaw bone is rotated by ``--jaw-angle``
about its local X axis in pose mode, for jaw-dominant vertices (jaw weight >= 0.5) and for
vertices the jaw does not reach (jaw weight < 1e-4). Animation is detached for the jaw test and
shape keys are zeroed, so the numbers come from the bone alone. Exit code 2 when the import fails.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import bpy
import numpy as np

MARKER = "BLENDER_CHECK_REPORT "


def _evaluated_points(obj: bpy.types.Object) -> np.ndarray:
    """(V, 3) world-space positions of the evaluated (deformed) mesh."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        mat = np.array(evaluated.matrix_world, dtype=np.float64)
        return co @ mat[:3, :3].T + mat[:3, 3]
    finally:
        evaluated.to_mesh_clear()


def _group_weights(obj: bpy.types.Object, group_name: str) -> np.ndarray:
    """(V,) weight of every vertex in the vertex group ``group_name`` (0 where absent)."""
    out = np.zeros(len(obj.data.vertices))
    group = obj.vertex_groups.get(group_name)
    if group is None:
        return out
    for v in obj.data.vertices:
        for g in v.groups:
            if g.group == group.index:
                out[v.index] = g.weight
    return out


def _fcurve_count(action: bpy.types.Action) -> int:
    """F-curves of a Blender 5 layered action (``Action.fcurves`` is gone in 5.0)."""
    total = 0
    for layer in getattr(action, "layers", []):
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", []):
                total += len(bag.fcurves)
    return total


def _image_role(node: bpy.types.Node, links: list) -> str:
    """Where an image node's colour ends: base_color, normal (through a Normal Map node) or other."""
    for link in links:
        if link.from_node != node:
            continue
        to = link.to_node
        if to.type == "BSDF_PRINCIPLED" and link.to_socket.name == "Base Color":
            return "base_color"
        if to.type == "NORMAL_MAP":
            return "normal"
    return "other"


def _materials(obj: bpy.types.Object) -> list[dict]:
    out = []
    for slot in obj.material_slots:
        mat = slot.material
        if mat is None or mat.node_tree is None:
            continue
        links = list(mat.node_tree.links)
        images = []
        for node in mat.node_tree.nodes:
            if node.type != "TEX_IMAGE" or node.image is None:
                continue
            img = node.image
            width, height = img.size[0], img.size[1]  # accessing size loads the file
            images.append(
                {
                    "name": img.name,
                    "file": bpy.path.abspath(img.filepath),
                    "colorspace": img.colorspace_settings.name,
                    "role": _image_role(node, links),
                    "size": [width, height],
                    "loaded": bool(img.has_data and width > 0 and height > 0),
                }
            )
        out.append({"name": mat.name, "images": images})
    return out


def _jaw_test(arm: bpy.types.Object, mesh_obj: bpy.types.Object, angle: float) -> dict:
    for owner in (arm, mesh_obj.data.shape_keys):
        if owner is not None and owner.animation_data is not None:
            owner.animation_data.action = None
    if mesh_obj.data.shape_keys is not None:
        for key in mesh_obj.data.shape_keys.key_blocks:
            key.value = 0.0
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="POSE")
    for pb in arm.pose.bones:
        pb.rotation_mode = "XYZ"
        pb.rotation_euler = (0.0, 0.0, 0.0)
        pb.location = (0.0, 0.0, 0.0)
        pb.scale = (1.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    before = _evaluated_points(mesh_obj)
    arm.pose.bones["jaw"].rotation_euler = (angle, 0.0, 0.0)
    bpy.context.view_layer.update()
    after = _evaluated_points(mesh_obj)
    bpy.ops.object.mode_set(mode="OBJECT")
    moved = np.linalg.norm(after - before, axis=1)
    jaw = _group_weights(mesh_obj, "jaw")
    dominant, free = jaw >= 0.5, jaw < 1e-4
    return {
        "angle_rad": angle,
        "n_dominant": int(dominant.sum()),
        "n_free": int(free.sum()),
        "dominant_max_m": float(moved[dominant].max()) if dominant.any() else 0.0,
        "dominant_mean_m": float(moved[dominant].mean()) if dominant.any() else 0.0,
        "free_max_m": float(moved[free].max()) if free.any() else 0.0,
    }


def _rest_points(mesh_obj: bpy.types.Object) -> list:
    """The undeformed mesh's world points, Blender Z-up turned back into Y-up, metres."""
    co = np.empty(len(mesh_obj.data.vertices) * 3, dtype=np.float64)
    mesh_obj.data.vertices.foreach_get("co", co)
    mat = np.array(mesh_obj.matrix_world, dtype=np.float64)
    p = co.reshape(-1, 3) @ mat[:3, :3].T + mat[:3, 3]
    return np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1).tolist()


def _frame_points(mesh_obj: bpy.types.Object, frames: list[int], first: int) -> dict[str, list]:
    """Evaluated points at Blender frame ``first + f``, Blender Z-up turned back into Y-up."""
    scene = bpy.context.scene
    out = {}
    for f in frames:
        scene.frame_set(first + f)
        p = _evaluated_points(mesh_obj)
        out[str(f)] = np.stack([p[:, 0], p[:, 2], -p[:, 1]], axis=1).tolist()
    scene.frame_set(scene.frame_start)
    return out


def _import(path: Path) -> None:
    """USD through Blender's USD importer; .glb/.gltf through its glTF importer (the engine-side check)."""
    if path.suffix.lower() in (".glb", ".gltf"):
        result = bpy.ops.import_scene.gltf(filepath=str(path))
    else:
        result = bpy.ops.wm.usd_import(
            filepath=str(path),
            import_skeletons=True,
            import_blendshapes=True,
            import_usd_preview=True,
            set_frame_range=True,
        )
    if "FINISHED" not in result:
        raise RuntimeError(f"import returned {sorted(result)}")


def check(path: Path, jaw_angle: float, frames: list[int] | None = None) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    _import(path)
    objects = list(bpy.context.scene.objects)
    # the skinned mesh is the one an Armature modifier deforms (glTF import adds a bone-shape mesh)
    skinned = [
        (o, m.object) for o in objects if o.type == "MESH" for m in o.modifiers if m.type == "ARMATURE" and m.object
    ]
    if not skinned or len({a.name for _, a in skinned}) != 1:
        raise RuntimeError(f"expected skinned meshes on one armature, got {[(o.name, o.type) for o in objects]}")
    # one mesh per part: the skin ("Head") is the main one; the others are reported by name
    heads = [pair for pair in skinned if pair[0].name.split(".")[0] == "Head"]
    mesh_obj, arm = heads[0] if heads else max(skinned, key=lambda pair: len(pair[0].data.vertices))
    scene = bpy.context.scene
    keys = mesh_obj.data.shape_keys
    actions = []
    for owner in (arm, keys):
        if owner is not None and owner.animation_data is not None and owner.animation_data.action is not None:
            act = owner.animation_data.action
            actions.append(
                {
                    "owner": owner.name,
                    "action": act.name,
                    "fcurves": _fcurve_count(act),
                    "frame_range": [float(act.frame_range[0]), float(act.frame_range[1])],
                }
            )
    first_frame = int(round(min(a["frame_range"][0] for a in actions))) if actions else scene.frame_start
    report = {
        "blender": bpy.app.version_string,
        "file": str(path),
        "objects": [{"name": o.name, "type": o.type} for o in objects],
        "bones": [{"name": b.name, "parent": b.parent.name if b.parent else None} for b in arm.data.bones],
        "vertex_groups": [g.name for g in mesh_obj.vertex_groups],
        "armature_modifier": [m.object.name for m in mesh_obj.modifiers if m.type == "ARMATURE" and m.object],
        "n_vertices": len(mesh_obj.data.vertices),
        "n_faces": len(mesh_obj.data.polygons),
        "uv_maps": [uv.name for uv in mesh_obj.data.uv_layers],
        "shape_keys": [
            {"name": k.name, "slider_min": k.slider_min, "slider_max": k.slider_max}
            for k in (keys.key_blocks if keys else [])
        ],
        "basis": keys.reference_key.name if keys else None,
        "materials": _materials(mesh_obj),
        "animation": {
            "actions": actions,
            "frame_start": scene.frame_start,
            "frame_end": scene.frame_end,
            "fps": scene.render.fps / scene.render.fps_base,
        }
        if actions
        else None,
    }
    if frames:
        report["rest_points"] = _rest_points(mesh_obj)
        report["frame_points"] = _frame_points(mesh_obj, frames, first_frame)
    report["parts"] = {
        o.name.split(".")[0]: {
            "n_vertices": len(o.data.vertices),
            "n_faces": len(o.data.polygons),
            "materials": [m["name"] for m in _materials(o)],
            "n_shape_keys": len(o.data.shape_keys.key_blocks) - 1 if o.data.shape_keys else 0,
            "vertex_groups": [g.name for g in o.vertex_groups],
        }
        for o, _ in skinned
    }
    report["eye_test"] = {o.name.split(".")[0]: _bone_test(arm, o, "left_eye", 0.3) for o, _ in skinned}
    report["jaw_test"] = _jaw_test(arm, mesh_obj, jaw_angle)
    return report


def _bone_test(arm: bpy.types.Object, mesh_obj: bpy.types.Object, bone: str, angle: float) -> float:
    """Largest displacement (m) of ``mesh_obj``'s evaluated points when ``bone`` turns by ``angle`` about its X."""
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="POSE")
    for pb in arm.pose.bones:
        pb.rotation_mode = "XYZ"
        pb.rotation_euler = (0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    before = _evaluated_points(mesh_obj)
    arm.pose.bones[bone].rotation_euler = (angle, 0.0, 0.0)
    bpy.context.view_layer.update()
    after = _evaluated_points(mesh_obj)
    arm.pose.bones[bone].rotation_euler = (0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    bpy.ops.object.mode_set(mode="OBJECT")
    return float(np.linalg.norm(after - before, axis=1).max())


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("usd", type=Path)
    parser.add_argument("--report", type=Path, default=None, help="also write the JSON report here")
    parser.add_argument("--jaw-angle", type=float, default=0.3, help="jaw rotation in radians")
    parser.add_argument("--frames", default="", help="comma-separated animation frames to report points at")
    args = parser.parse_args(argv)
    frames = [int(f) for f in args.frames.split(",") if f.strip()]
    if not args.usd.is_file():
        print(f"{args.usd}: no such file", file=sys.stderr)
        return 2
    try:
        report = check(args.usd.resolve(), args.jaw_angle, frames)
    except RuntimeError as err:
        print(f"{args.usd}: Blender import failed: {err}", file=sys.stderr)
        return 2
    text = json.dumps(report)
    if args.report is not None:
        args.report.write_text(text)
    print(MARKER + text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
