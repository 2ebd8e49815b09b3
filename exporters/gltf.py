"""glTF 2.0 binary (GLB) export of an `AvatarAsset` LOD, for engines (Godot, Unity, three.js).

One skinned mesh per part of the LOD (``Head`` = the skin, ``LeftEye``, ``RightEye``, ``Hair``,
``Clothing``; `pipeline.asset.split_parts`), each with ``extras.part``, a material per part and the
morph targets that reach it; every mesh has POSITION, NORMAL, TEXCOORD_0 (V flipped: glTF's UV origin is the
image's top-left), TANGENT (MikkTSpace-style, from the UVs), JOINTS_0/WEIGHTS_0 (4 influences),
morph targets stored as glTF sparse accessors and named in ``mesh.extras.targetNames``; a skin
whose 5 joints are a node hierarchy with inverse bind matrices; a metal-free PBR material with the
LOD's albedo (sRGB) as ``baseColorTexture`` and its tangent-space normal map (OpenGL +Y) as
``normalTexture``, both embedded; optionally one animation (joint rotations + morph weights).

Textures are files beside the glb by default (``images[].uri`` = ``textures/<id>_<lod>_<role>.png``,
the very files the USD asset uses, so a delivery stores each map once); ``embed_textures=True``
writes a self-contained glb instead. Samplers clamp at the atlas border like the USD material.
A constant normal map is left out (the material's ``extras.normalMap`` says ``flat``).
Before writing, the LOD is cleaned like the USD file's (`exporters.mesh_clean`), each part gets the
area-weighted normals of its own faces, and morph targets keep only the points they move by at
least ``min_offset`` (`exporters.sparse_shapes`; stated in ``asset.extras.ganhead``).

The asset frame (metres, Y up, face towards +Z) is glTF's frame, so points are written as they
are. Vertices are split where a point has several UVs (UV seams); the split copies carry the
point's skin weights and blendshape offsets. Written with numpy and the standard library only
(`exporters.gltf_glb`): the format is a JSON header plus one binary buffer, and writing it
directly keeps sparse accessors, alignment and bounds under our control with no extra dependency.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from exporters.defaults import BLENDSHAPE_WEIGHTS
from exporters.gltf_glb import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, GlbBuilder
from exporters.gltf_morphs import (
    MorphTarget,
    joint_rotation_curves,
    matrix_to_quaternion,
    plan_targets,
    source_weights,
    target_weights,
)
from exporters.mesh_clean import clean_lod, export_parts, open_reason
from exporters.shape_sets import ShapeSets
from exporters.sparse_shapes import DEFAULT_MIN_OFFSET_M, drop_small_offsets
from exporters.textures import is_flat_normal_map, texture_file_name, texture_suffix, write_texture_once
from pipeline import __version__
from pipeline.asset import (
    AvatarAsset,
    LodMesh,
    Skeleton,
    part_material_name,
    part_prim_name,
    restrict_to_part,
)
from pipeline.errors import UserError
from pipeline.geometry.attributes import vertex_normals
from pipeline.geometry.tangents import split_seams, vertex_tangents

MESH_NAME = "Head"
MATERIAL_NAME = "Skin"
ANIMATION_NAME = "Anim"
_LINEAR = 9729
_LINEAR_MIPMAP_LINEAR = 9987
_CLAMP_TO_EDGE = 33071
QUANTIZATION = "KHR_mesh_quantization"


class FlameMotion(Protocol):
    """What `export_glb` reads from an animation (`pipeline.animation.sequence.FlameSequence` fits).

    Attributes:
        pose: (T, 15) float axis-angle radians of root, neck, jaw, left_eye, right_eye
            (asset-frame axes).
        expression: (T, 50) float FLAME expression coefficients ψ.
        fps: frames per second (> 0).
    """

    pose: Any
    expression: Any
    fps: float


def export_glb(
    asset: AvatarAsset,
    path: str | Path,
    *,
    lod: str = "lod0",
    blendshape_weights: str = BLENDSHAPE_WEIGHTS,
    animation: FlameMotion | None = None,
    embed_textures: bool = False,
    min_offset: float = DEFAULT_MIN_OFFSET_M,
    quantize: bool = False,
    shape_sets: ShapeSets | None = None,
    albedo_jpeg_quality: int | None = None,
    normal_map: bool = True,
    sparse_morphs: bool = True,
) -> Path:
    """Write one LOD of ``asset`` as a glTF 2.0 binary.

    Args:
        asset: the avatar; points in the asset frame (metres, Y up, +Z forward), bind pose.
        path: output file, must end in ``.glb``; its folder is created; written atomically.
        lod: name of the LOD to write (``lod0`` … ``lodN``).
        blendshape_weights: ``split`` (signed FLAME shapes become ``_pos``/``_neg`` targets whose
            weights stay in [0, 1]) or ``signed``. ``mesh.extras.targetScales`` holds, per target,
            the signed source weight that target weight 1 stands for (negative on ``_neg``), as
            the USD file's ``ganhead:blendshapeScales``.
        animation: optional sequence with ``pose`` (T, 15) radians, ``expression`` (T, 50) and
            ``fps``; written as one animation ``Anim`` of joint rotations and morph weights,
            keyed at ``t / fps`` seconds.
        embed_textures: store the maps inside the glb (self-contained) instead of referencing
            ``textures/<id>_<lod>_<role>.png`` beside it (written there when missing or different).
        min_offset: metres; morph-target offsets shorter than this are left out.
        quantize: ``KHR_mesh_quantization`` (declared in ``extensionsUsed`` and ``extensionsRequired``):
            morph-target displacements as normalised int16 (0.03 mm steps), normals and tangents as
            normalised int8, UVs and skin weights as normalised uint16 (weights summing exactly to 1),
            joints as uint8; positions stay float.
        shape_sets: which blendshape sets each LOD carries (`exporters.shape_sets`); None: all.
        albedo_jpeg_quality: reference the albedo as ``textures/…_albedo.jpg`` at this JPEG quality
            (None: PNG); embedded textures are stored as the source files are.
        normal_map: False leaves the LOD's normal map out (the material says ``flat``: shade with
            the mesh normals, no TANGENT written).
        sparse_morphs: False writes every morph target as a dense accessor. Godot 3.2.3's importer
            reads sparse and quantised morph targets as zero displacement (measured in CI), so a
            glb for Godot 3 needs ``sparse_morphs=False, quantize=False`` (dense float, the largest).

    Returns:
        The written path.

    Raises:
        UserError: bad path, unknown LOD or weight mode, inconsistent arrays, a missing or
            non-PNG/JPEG texture, or a malformed animation; the message names the field.
    """
    path = Path(path)
    if path.suffix.lower() != ".glb":
        raise UserError(f"{path}: expected a file name ending in .glb")
    if not min_offset >= 0:
        raise UserError(f"min_offset: expected a non-negative length in metres, got {min_offset!r}")
    mesh = _select_lod(asset, lod)
    skel = asset.skeleton
    _check_mesh(asset.asset_id, mesh, len(skel.joint_names))
    mesh = clean_lod(mesh)
    sequence = _read_sequence(animation) if animation is not None else None
    sets = shape_sets or ShapeSets()
    lod_index = [m.name for m in asset.lods].index(mesh.name)
    shapes = sets.select(mesh.blendshapes, lod_index)
    curves = source_weights(shapes, sequence[0], sequence[1]) if sequence is not None else None
    targets = drop_small_offsets(plan_targets(shapes, blendshape_weights, asset.rig_maps, curves), min_offset)

    gb = GlbBuilder(generator=f"ganhead-pipeline {__version__}")
    gb.gltf["asset"]["extras"] = _asset_extras(asset, mesh.name, blendshape_weights, min_offset)
    gb.gltf["asset"]["extras"]["ganhead"]["blendshapeSets"] = sets.by_lod([m.name for m in asset.lods])[mesh.name]
    joint_nodes = _joint_nodes(gb, skel)
    roots = [joint_nodes[j] for j in range(len(joint_nodes)) if int(skel.parents[j]) < 0]
    ibm = np.linalg.inv(np.asarray(skel.bind_transforms, dtype=np.float64)).astype(np.float32)
    skin = gb.add(
        "skins",
        {
            "name": "Skel",
            "joints": joint_nodes,
            "inverseBindMatrices": gb.accessor(ibm),
            "skeleton": roots[0],
        },
    )
    materials: dict[str, int | None] = {}
    images: dict[str, int] = {}
    texture_dir = None if embed_textures else path.parent
    mesh_nodes: list[tuple[int, list[MorphTarget]]] = []
    for piece in export_parts(mesh):
        part_targets = restrict_to_part(targets, mesh, piece)
        look = part_material_name(piece.part)
        if look not in materials:
            materials[look] = _material(
                gb, piece.mesh, asset.asset_id, look, images, texture_dir, albedo_jpeg_quality, normal_map
            )
        name = part_prim_name(piece.part)
        gltf_mesh = _part_mesh(
            gb, piece.mesh, part_targets, materials[look], name, blendshape_weights, quantize, sparse_morphs
        )
        gltf_mesh["extras"] = {**gltf_mesh.get("extras", {}), "part": piece.part}
        reason = open_reason(mesh, piece, (asset.metadata.get("open_parts") or {}).get(piece.part))
        if reason is not None:
            gltf_mesh["extras"]["openReason"] = reason
        node = gb.add("nodes", {"name": name, "mesh": gb.add("meshes", gltf_mesh), "skin": skin})
        mesh_nodes.append((node, part_targets))
    if quantize:
        gb.gltf["extensionsUsed"] = [QUANTIZATION]
        gb.gltf["extensionsRequired"] = [QUANTIZATION]
    gb.add("scenes", {"name": asset.asset_id, "nodes": [n for n, _ in mesh_nodes] + roots})
    gb.gltf["scene"] = 0

    if sequence is not None:
        pose, _expression, fps = sequence
        morphs = [(node, target_weights(t, curves or {}, len(pose))) for node, t in mesh_nodes if t]
        _animation(gb, joint_rotation_curves(skel, pose), fps, joint_nodes, morphs)

    path.parent.mkdir(parents=True, exist_ok=True)
    return gb.write(path)


def _part_mesh(
    gb: GlbBuilder,
    mesh: LodMesh,
    targets: list[MorphTarget],
    material: int | None,
    name: str,
    blendshape_weights: str,
    quantize: bool = False,
    sparse: bool = True,
) -> dict[str, Any]:
    """The glTF mesh of one part: seams split, tangents, skin attributes, sparse morph targets."""
    split = split_seams(mesh.faces, mesh.uv_faces, len(mesh.uvs))
    src = split.source
    positions = np.asarray(mesh.points, dtype=np.float32)[src]
    normals = _normals(mesh)[src]
    uvs = np.asarray(mesh.uvs, dtype=np.float64)[split.uv_index]
    normal_mapped = material is not None and "normalTexture" in gb.gltf["materials"][material]
    tangents = vertex_tangents(positions, normals, uvs, split.faces) if normal_mapped else None
    texcoord = np.stack([uvs[:, 0], 1.0 - uvs[:, 1]], axis=1).astype(np.float32)
    joints, weights = _skin(mesh, src)
    if quantize:  # KHR_mesh_quantization: 36 bytes a vertex instead of 72 (positions stay float)
        q_weights = _unorm16_weights(weights)  # a slot that rounds to 0 points at joint 0, as unused slots do
        attributes = {
            "POSITION": gb.accessor(positions, target=ARRAY_BUFFER, bounds=True),
            "NORMAL": gb.accessor(_snorm8(normals, pad=True), target=ARRAY_BUFFER, normalized=True, components=3),
            "TANGENT": None
            if tangents is None
            else gb.accessor(_snorm8(tangents), target=ARRAY_BUFFER, normalized=True),
            "TEXCOORD_0": gb.accessor(_unorm16(texcoord), target=ARRAY_BUFFER, normalized=True),
            "JOINTS_0": gb.accessor(np.where(q_weights > 0, joints, 0).astype(np.uint8), target=ARRAY_BUFFER),
            "WEIGHTS_0": gb.accessor(q_weights, target=ARRAY_BUFFER, normalized=True),
        }
    else:
        attributes = {
            "POSITION": gb.accessor(positions, target=ARRAY_BUFFER, bounds=True),
            "NORMAL": gb.accessor(normals, target=ARRAY_BUFFER),
            "TANGENT": None if tangents is None else gb.accessor(tangents, target=ARRAY_BUFFER),
            "TEXCOORD_0": gb.accessor(texcoord, target=ARRAY_BUFFER),
            "JOINTS_0": gb.accessor(joints, target=ARRAY_BUFFER),
            "WEIGHTS_0": gb.accessor(weights, target=ARRAY_BUFFER),
        }
    attributes = {k: v for k, v in attributes.items() if v is not None}  # TANGENT only under a normal map
    index_dtype = np.uint16 if split.n_vertices <= 0xFFFF else np.uint32
    indices = gb.accessor(split.faces.reshape(-1).astype(index_dtype), target=ELEMENT_ARRAY_BUFFER)
    primitive: dict[str, Any] = {"attributes": attributes, "indices": indices, "mode": 4}
    if material is not None:
        primitive["material"] = material
    gltf_mesh: dict[str, Any] = {"name": name, "primitives": [primitive]}
    if targets:
        primitive["targets"] = [
            {"POSITION": _target_accessor(gb, t, src, mesh.n_points, quantize, sparse)} for t in targets
        ]
        gltf_mesh["weights"] = [0.0] * len(targets)
        gltf_mesh["extras"] = {
            "targetNames": [t.name for t in targets],
            "targetScales": [float(t.scale) for t in targets],
            "blendshapeWeightMode": blendshape_weights,
        }
    return gltf_mesh


def _snorm8(unit: np.ndarray, pad: bool = False) -> np.ndarray:
    """Unit vectors (N, 3|4) as normalised int8 (``round(v · 127)``); ``pad`` adds a zero 4th byte (4-byte stride)."""
    q = np.round(np.clip(np.asarray(unit, dtype=np.float64), -1.0, 1.0) * 127.0).astype(np.int8)
    return np.concatenate([q, np.zeros((len(q), 1), np.int8)], axis=1) if pad else q


def _unorm16(values: np.ndarray) -> np.ndarray:
    """Values in [0, 1] as normalised uint16 (``round(v · 65535)``; 1/65535 steps, 0.03 texels at 2048²)."""
    return np.round(np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0) * 65535.0).astype(np.uint16)


def _unorm16_weights(weights: np.ndarray) -> np.ndarray:
    """(N, 4) skin weights as normalised uint16 rows that sum to exactly 65535 (rounding given to the largest)."""
    q = np.round(np.asarray(weights, dtype=np.float64) * 65535.0).astype(np.int64)
    rows = np.arange(len(q))
    largest = np.argmax(q, axis=1)
    q[rows, largest] += 65535 - q.sum(axis=1)
    return q.astype(np.uint16)


def _normals(mesh: LodMesh) -> np.ndarray:
    """(V, 3) float32 unit normals: the asset's, renormalised; computed where absent or zero."""
    computed = vertex_normals(mesh.points, mesh.faces)
    if mesh.normals is None:
        return computed
    given = np.asarray(mesh.normals, dtype=np.float64)
    length = np.linalg.norm(given, axis=1, keepdims=True)
    ok = np.isfinite(length[:, 0]) & (length[:, 0] > 1e-12)
    out = computed.astype(np.float64)
    out[ok] = given[ok] / length[ok]
    return out.astype(np.float32)


def _select_lod(asset: AvatarAsset, lod: str) -> LodMesh:
    for mesh in asset.lods:
        if mesh.name == lod:
            return mesh
    names = ", ".join(m.name for m in asset.lods) or "none"
    raise UserError(f"asset {asset.asset_id}: lod: no LOD named {lod!r} (has {names})")


def _check_mesh(asset_id: str, mesh: LodMesh, n_joints: int) -> None:
    where = f"asset {asset_id} {mesh.name}"
    v = mesh.n_points

    def expect(ok: bool, field: str, what: str) -> None:
        if not ok:
            raise UserError(f"{where}: {field}: expected {what}")

    expect(mesh.points.ndim == 2 and mesh.points.shape[1] == 3 and v > 0, "points", "(V, 3) with V > 0")
    expect(np.all(np.isfinite(mesh.points)), "points", "finite values")
    expect(mesh.faces.ndim == 2 and mesh.faces.shape[1] == 3 and len(mesh.faces) > 0, "faces", "(F, 3), F > 0")
    expect(int(mesh.faces.min()) >= 0 and int(mesh.faces.max()) < v, "faces", f"indices in [0, {v})")
    expect(mesh.uvs.ndim == 2 and mesh.uvs.shape[1] == 2 and len(mesh.uvs) > 0, "uvs", "(T, 2) with T > 0")
    expect(mesh.uv_faces.shape == mesh.faces.shape, "uv_faces", f"shape {mesh.faces.shape} like faces")
    expect(
        int(mesh.uv_faces.min()) >= 0 and int(mesh.uv_faces.max()) < len(mesh.uvs),
        "uv_faces",
        f"indices in [0, {len(mesh.uvs)})",
    )
    for field in ("joint_indices", "joint_weights"):
        arr = getattr(mesh, field)
        expect(arr.shape == (v, 4), field, f"shape ({v}, 4)")
    expect(
        int(mesh.joint_indices.min()) >= 0 and int(mesh.joint_indices.max()) < n_joints,
        "joint_indices",
        f"indices in [0, {n_joints})",
    )
    jw = np.asarray(mesh.joint_weights, dtype=np.float64)
    expect(bool(np.all(np.isfinite(jw)) and np.all(jw >= 0)), "joint_weights", "finite, non-negative weights")
    expect(bool(np.all(jw.sum(axis=1) > 0)), "joint_weights", "a positive weight on every point")
    if mesh.normals is not None:
        expect(mesh.normals.shape == (v, 3), "normals", f"shape ({v}, 3)")
    seen: set[str] = set()
    for shape in mesh.blendshapes:
        name = f"blendshapes[{shape.name}]"
        expect(shape.name not in seen, name, "a unique name")
        seen.add(shape.name)
        k = len(shape.point_indices)
        expect(shape.offsets.shape == (k, 3), f"{name}.offsets", f"shape ({k}, 3) like point_indices")
        expect(bool(np.all(np.isfinite(shape.offsets))), f"{name}.offsets", "finite values")
        if k:
            pi = np.asarray(shape.point_indices)
            expect(int(pi.min()) >= 0 and int(pi.max()) < v, f"{name}.point_indices", f"indices in [0, {v})")


def _read_sequence(animation: Any) -> tuple[np.ndarray, np.ndarray, float]:
    try:
        pose = np.asarray(animation.pose, dtype=np.float64)
        expression = np.asarray(animation.expression, dtype=np.float64)
        fps = float(animation.fps)
    except (AttributeError, TypeError, ValueError) as err:
        raise UserError(f"animation: expected an object with pose (T, 15), expression (T, 50) and fps ({err})") from err
    if pose.ndim != 2 or pose.shape[1] != 15 or len(pose) < 1:
        raise UserError(f"animation.pose: expected shape (T, 15) with T >= 1, got {pose.shape}")
    if expression.ndim != 2 or len(expression) != len(pose) or expression.shape[1] > 50:
        raise UserError(f"animation.expression: expected shape ({len(pose)}, 50), got {expression.shape}")
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(expression))):
        raise UserError("animation: expected finite pose and expression values")
    if not np.isfinite(fps) or fps <= 0:
        raise UserError(f"animation.fps: expected a positive number, got {fps}")
    return pose, expression, fps


def _skin(mesh: LodMesh, src: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 4) uint16 joints and (N, 4) float32 weights summing to 1 (float32 rounding fixed on the largest)."""
    jw = np.asarray(mesh.joint_weights, dtype=np.float64)[src]
    ji = np.asarray(mesh.joint_indices, dtype=np.int64)[src]
    jw = jw / jw.sum(axis=1, keepdims=True)
    ji = np.where(jw > 0, ji, 0)  # unused slots point at joint 0 with weight 0
    w32 = jw.astype(np.float32)
    largest = np.argmax(w32, axis=1)
    rows = np.arange(len(w32))
    rest = w32.sum(axis=1, dtype=np.float64) - w32[rows, largest]
    w32[rows, largest] = (1.0 - rest).astype(np.float32)
    return ji.astype(np.uint16), w32


def _target_accessor(
    gb: GlbBuilder, target: MorphTarget, src: np.ndarray, n_points: int, quantize: bool = False, sparse: bool = True
) -> int:
    """POSITION displacement of one target over the glTF vertices: sparse unless dense is smaller.

    Quantised targets (``KHR_mesh_quantization``, normalised int16) are always sparse: 2 or 4
    bytes of index plus 6 of value are less than a dense float's 12. ``sparse=False`` writes every
    target dense (Godot 3 reads neither sparse nor quantised morph targets; see `export_glb`).
    """
    point_indices = np.asarray(target.point_indices, dtype=np.int64)
    dense = np.zeros((n_points, 3), dtype=np.float32)
    dense[point_indices] = np.asarray(target.offsets, dtype=np.float32)
    reached = np.zeros(n_points, dtype=bool)
    reached[point_indices] = True
    idx = np.nonzero(reached[src])[0]
    count = len(src)
    if len(idx) == 0:
        return gb.add("accessors", {"componentType": 5126, "count": count, "type": "VEC3",
                                    "min": [0.0] * 3, "max": [0.0] * 3})  # fmt: skip
    index_bytes = 2 if count <= 0xFFFF else 4
    if not sparse and quantize:
        values = np.round(np.clip(dense[src].astype(np.float64), -1.0, 1.0) * 32767.0).astype(np.int16)
        return gb.accessor(values, bounds=True, normalized=True)
    if not sparse or (not quantize and len(idx) * (12 + index_bytes) >= 12 * count):  # sparse would not be smaller
        return gb.accessor(dense[src], bounds=True)
    return gb.sparse_accessor(count, idx, dense[src[idx]], quantize=quantize)


def _image_mime(path: Path, role: str, where: str) -> str:
    try:
        head = path.read_bytes()[:8]
    except OSError as err:
        raise UserError(f"{where}: textures.{role}: cannot read {path} ({err.strerror})") from err
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "image/png"
    if head.startswith(b"\xff\xd8\xff"):
        return "image/jpeg"
    raise UserError(f"{where}: textures.{role}: {path} is not a PNG or JPEG image (glTF allows only those)")


def _material(
    gb: GlbBuilder,
    mesh: LodMesh,
    asset_id: str,
    name: str = MATERIAL_NAME,
    shared: dict[str, int] | None = None,
    texture_dir: Path | None = None,
    albedo_jpeg_quality: int | None = None,
    normal_map: bool = True,
) -> int | None:
    """A PBR material with the LOD's textures; ``shared`` (role:file → texture) adds each image once.

    With ``texture_dir`` the images are files in ``texture_dir/textures`` referenced by relative
    ``uri``; without it they are embedded in the binary buffer.
    """
    where = f"asset {asset_id} {mesh.name}"
    textures = {}
    flat_normal = False
    shared = {} if shared is None else shared
    for role in ("albedo", "normal"):
        file = mesh.textures.get(role)
        if file is None:
            continue
        file = Path(file)
        key = f"{role}:{file}"
        if key not in shared:
            mime = _image_mime(file, role, where)
            if role == "normal" and (not normal_map or is_flat_normal_map(file)):
                flat_normal = True
                continue
            image_name = f"{mesh.name}_{role}"
            if texture_dir is None:
                image = gb.add(
                    "images", {"name": image_name, "mimeType": mime, "bufferView": gb.buffer_view(file.read_bytes())}
                )
            else:
                suffix = texture_suffix(role, albedo_jpeg_quality)
                rel = f"textures/{texture_file_name(asset_id, mesh.name, role, suffix)}"
                write_texture_once(
                    file, texture_dir / rel, "sRGB" if role == "albedo" else "raw", albedo_jpeg_quality or 90
                )
                mime = "image/jpeg" if suffix == ".jpg" else mime
                image = gb.add("images", {"name": image_name, "mimeType": mime, "uri": rel})
            if "samplers" not in gb.gltf:
                gb.add(
                    "samplers",
                    {
                        "magFilter": _LINEAR,
                        "minFilter": _LINEAR_MIPMAP_LINEAR,
                        "wrapS": _CLAMP_TO_EDGE,
                        "wrapT": _CLAMP_TO_EDGE,
                    },
                )
            shared[key] = gb.add("textures", {"sampler": 0, "source": image})
        textures[role] = shared[key]
    if not textures:
        return None
    pbr: dict[str, Any] = {"metallicFactor": 0.0, "roughnessFactor": 0.6}
    material: dict[str, Any] = {"name": name, "pbrMetallicRoughness": pbr}
    if "albedo" in textures:
        pbr["baseColorTexture"] = {"index": textures["albedo"]}
    if "normal" in textures:
        material["normalTexture"] = {"index": textures["normal"]}
        material["extras"] = {"normalMap": "texture"}
    elif flat_normal:
        material["extras"] = {"normalMap": "flat"}
    return gb.add("materials", material)


def _joint_nodes(gb: GlbBuilder, skel: Skeleton) -> list[int]:
    """Add one node per joint (TRS from the parent-local rest transforms); returns node indices."""
    nodes: list[int] = []
    for j, name in enumerate(skel.joint_names):
        m = np.asarray(skel.rest_transforms[j], dtype=np.float64)
        scale = np.linalg.norm(m[:3, :3], axis=0)
        if np.any(scale < 1e-12) or np.linalg.det(m[:3, :3]) <= 0:
            raise UserError(f"skeleton.rest_transforms[{j}] ({name}): expected a rotation with positive scale")
        node: dict[str, Any] = {"name": name}
        t = m[:3, 3]
        if np.any(t != 0):
            node["translation"] = [float(x) for x in t]
        q = matrix_to_quaternion(m[:3, :3] / scale)
        if not np.allclose(q, [0, 0, 0, 1], atol=1e-12):
            node["rotation"] = [float(x) for x in q]
        if not np.allclose(scale, 1.0, atol=1e-9):
            node["scale"] = [float(x) for x in scale]
        nodes.append(gb.add("nodes", node))
    for j in range(len(nodes)):
        parent = int(skel.parents[j])
        if parent >= 0:
            gb.gltf["nodes"][nodes[parent]].setdefault("children", []).append(nodes[j])
    return nodes


def _animation(
    gb: GlbBuilder,
    rotations: np.ndarray,
    fps: float,
    joint_nodes: list[int],
    morphs: list[tuple[int, np.ndarray]],
) -> None:
    """One clip: (J, T, 4) joint rotations and, per mesh node, (T, n_targets) morph weights, keyed at t / fps s."""
    n_frames = rotations.shape[1]
    times = gb.accessor((np.arange(n_frames) / fps).astype(np.float32), bounds=True)
    samplers: list[dict[str, Any]] = []
    channels: list[dict[str, Any]] = []
    for j, node in enumerate(joint_nodes):
        samplers.append({"input": times, "output": gb.accessor(rotations[j]), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": "rotation"}})
    for mesh_node, morph in morphs:
        samplers.append({"input": times, "output": gb.accessor(morph.reshape(-1)), "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": mesh_node, "path": "weights"}})
    gb.add("animations", {"name": ANIMATION_NAME, "samplers": samplers, "channels": channels})


def _jsonable(value: Any) -> Any:
    return json.loads(json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


def _asset_extras(asset: AvatarAsset, lod: str, mode: str, min_offset: float) -> dict[str, Any]:
    return {
        "ganhead": {
            "assetId": asset.asset_id,
            "lod": lod,
            "lods": [m.name for m in asset.lods],
            "blendshapeWeightMode": mode,
            "blendshapeMinOffset": float(min_offset),
            "contentHash": asset.content_hash(),
            "metadata": _jsonable(asset.metadata),
        }
    }
