"""`AvatarAsset`: the one hand-off between the model side and the exporters.

Plain dataclasses of numpy arrays and paths; no torch. Every array is in the **asset frame**:
metres, Y up, the face looking towards +Z, subject's left towards +X, points in the bind
(canonical) pose. Matrices are 4x4 in the *column-vector* convention (``p' = M @ p``); the USD
exporter transposes them into Gf's row-vector convention.

Blendshape offsets are the displacement, in metres, for a blendshape weight of 1. For the FLAME
sets that means ``exp_XX`` = offset per unit of ψ_XX and ``pose_XX`` = offset per unit of the
36-d pose feature entry XX (R − I of the four non-root joints, row-major), exactly as FLAME's
``shapedirs``/``posedirs`` columns.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

JOINT_NAMES: tuple[str, ...] = ("root", "neck", "jaw", "left_eye", "right_eye")
JOINT_PARENTS: tuple[int, ...] = (-1, 0, 1, 1, 1)
INFLUENCES = 4
AVATAR_PARTS = ("skin", "left_eye", "right_eye", "hair", "clothing")  # part label = index


@dataclass
class BlendShape:
    """One sparse blendshape target.

    Attributes:
        name: USD/glTF target name, e.g. ``exp_00``, ``pose_12`` or ``jawOpen``.
        offsets: (K, 3) float32, metres, asset frame, the displacement at weight 1.
        point_indices: (K,) int32 indices into the LOD's points.
        group: which set it belongs to: ``expression``, ``pose`` or ``arkit``.
    """

    name: str
    offsets: np.ndarray
    point_indices: np.ndarray
    group: str = "expression"

    def dense(self, n_points: int) -> np.ndarray:
        """(n_points, 3) float32 offsets with zeros where the shape does not reach."""
        out = np.zeros((n_points, 3), dtype=np.float32)
        out[self.point_indices] = self.offsets
        return out


@dataclass
class LodMesh:
    """One level of detail of the avatar's surface.

    Attributes:
        name: ``lod0`` (finest) … ``lodN``.
        points: (V, 3) float32, metres, asset frame, bind pose.
        faces: (F, 3) int32 triangle vertex indices, counter-clockwise seen from outside.
        uvs: (T, 2) float32 texture coordinates in [0, 1], origin bottom-left (USD/OpenGL).
        uv_faces: (F, 3) int32 indices into ``uvs`` per face corner (indexed faceVarying).
        joint_indices: (V, 4) int32 indices into the skeleton's joints, sorted by weight.
        joint_weights: (V, 4) float32, non-negative, descending, each row sums to 1.
        normals: (V, 3) float32 unit vertex normals in the asset frame, or None.
        blendshapes: the sparse targets, in export order.
        textures: texture role (``albedo``, ``normal``) → image file.
        face_parts: part name (``skin``, ``left_eye``, …) → (F_k,) int32 face indices.
    """

    name: str
    points: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    uv_faces: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    normals: np.ndarray | None = None
    blendshapes: list[BlendShape] = field(default_factory=list)
    textures: dict[str, Path] = field(default_factory=dict)
    face_parts: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_points(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def blendshape(self, name: str) -> BlendShape:
        """The target called ``name``; KeyError names the missing target."""
        for shape in self.blendshapes:
            if shape.name == name:
                return shape
        raise KeyError(f"{self.name}: no blendshape named {name!r}")


@dataclass
class Skeleton:
    """The FLAME-layout joint hierarchy.

    Attributes:
        joint_names: joint names in order (``JOINT_NAMES``).
        parents: (J,) int parent index per joint, -1 for the root.
        bind_transforms: (J, 4, 4) float64 world-space joint transforms at bind time.
        rest_transforms: (J, 4, 4) float64 parent-local joint transforms of the rest pose.
    """

    joint_names: tuple[str, ...]
    parents: np.ndarray
    bind_transforms: np.ndarray
    rest_transforms: np.ndarray

    @property
    def joint_paths(self) -> list[str]:
        """UsdSkel joint paths such as ``root/neck/jaw``."""
        paths: list[str] = []
        for i, name in enumerate(self.joint_names):
            parent = int(self.parents[i])
            paths.append(name if parent < 0 else f"{paths[parent]}/{name}")
        return paths


@dataclass
class RigMaps:
    """How animation parameters drive the rig.

    Attributes:
        arkit_names: the 52 ARKit blendshape names in a fixed order.
        arkit_to_expression: (52, 50) float32: ψ contributed by ARKit weight 1 of each unit.
        arkit_to_pose: (52, 15) float32: FLAME pose (axis-angle, radians, 5 joints × 3)
            contributed by ARKit weight 1 of each unit (jaw and eye units).
    """

    arkit_names: tuple[str, ...]
    arkit_to_expression: np.ndarray
    arkit_to_pose: np.ndarray

    @classmethod
    def of_head_model(cls, head_model: Any) -> RigMaps | None:
        """A FLAME-layout head model's ARKit maps (``arkit_names``, ``arkit_to_*``), or None when it has none."""
        if head_model is None or head_model.arkit_to_expression is None or head_model.arkit_to_pose is None:
            return None
        if not head_model.arkit_names:
            return None
        return cls(
            tuple(head_model.arkit_names),
            np.asarray(head_model.arkit_to_expression, dtype=np.float32),
            np.asarray(head_model.arkit_to_pose, dtype=np.float32),
        )


@dataclass
class AvatarAsset:
    """Everything an exporter needs for one avatar.

    Attributes:
        asset_id: sanitised identifier, safe as a file name and a USD prim name.
        lods: meshes from finest (``lod0``) to coarsest.
        skeleton: joints, bind and rest transforms.
        rig_maps: ARKit → (ψ, θ) maps, or None when the source has none.
        metadata: JSON-serialisable facts: ``source`` (sample | fit | head), ``seed`` or ``scan``,
            ``latent_hash``, ``betas`` (list of float), ``model_hash``.
    """

    asset_id: str
    lods: list[LodMesh]
    skeleton: Skeleton
    rig_maps: RigMaps | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def content_hash(self) -> str:
        """sha256 over every array and name, stable across runs and machines."""
        digest = hashlib.sha256(self.asset_id.encode())
        for lod in self.lods:
            digest.update(lod.name.encode())
            for arr in (lod.points, lod.faces, lod.uvs, lod.uv_faces, lod.joint_indices, lod.joint_weights):
                digest.update(np.ascontiguousarray(arr).tobytes())
            for shape in lod.blendshapes:
                digest.update(shape.name.encode())
                digest.update(np.ascontiguousarray(shape.offsets).tobytes())
                digest.update(np.ascontiguousarray(shape.point_indices).tobytes())
        digest.update(np.ascontiguousarray(self.skeleton.bind_transforms).tobytes())
        return digest.hexdigest()


PART_PRIM_NAMES = {
    "skin": "Head",
    "left_eye": "LeftEye",
    "right_eye": "RightEye",
    "hair": "Hair",
    "clothing": "Clothing",
}
PART_MATERIALS = {"skin": "Skin", "left_eye": "Eyes", "right_eye": "Eyes", "hair": "Hair", "clothing": "Clothing"}


def part_prim_name(part: str) -> str:
    """The mesh prim / glTF mesh name of a part: ``Head`` for the skin, ``LeftEye``, ``Hair``, …"""
    if part in PART_PRIM_NAMES:
        return PART_PRIM_NAMES[part]
    return "".join(word.capitalize() for word in part.split("_") if word.isalnum()) or "Part"


def part_material_name(part: str) -> str:
    """The material a part binds: ``Skin``, ``Eyes`` (both eyeballs), ``Hair``, ``Clothing``, …"""
    return PART_MATERIALS.get(part, part_prim_name(part))


@dataclass
class PartMesh:
    """One part of a LOD as its own mesh (`split_parts`).

    Attributes:
        part: the part name (``skin``, ``left_eye``, ``hair``, …).
        mesh: the part's `LodMesh`.
        source_points: (V_part,) int64 index of each of its points in the LOD.
    """

    part: str
    mesh: LodMesh
    source_points: np.ndarray


def split_parts(lod: LodMesh) -> list[PartMesh]:
    """One mesh per part of ``lod`` (its ``face_parts``), in part order; the whole LOD as ``skin`` without parts.

    Each part keeps only its own points (renumbered, order kept), UVs, influences and the
    blendshape offsets on its points (shapes that do not reach the part are left out). A point on
    the border of two parts belongs to both, so the parts together cover the surface without gaps.
    """
    parts = {name: np.asarray(f, np.int64) for name, f in lod.face_parts.items() if len(f)}
    if len(parts) <= 1:
        name = next(iter(parts), "skin")
        return [PartMesh(name, lod, np.arange(lod.n_points, dtype=np.int64))]
    out = []
    for name, face_idx in parts.items():
        faces = np.asarray(lod.faces, np.int64)[face_idx]
        used = np.unique(faces)
        remap = np.full(lod.n_points, -1, np.int64)
        remap[used] = np.arange(len(used))
        uv_faces = np.asarray(lod.uv_faces, np.int64)[face_idx]
        uv_used = np.unique(uv_faces)
        uv_remap = np.full(len(lod.uvs), -1, np.int64)
        uv_remap[uv_used] = np.arange(len(uv_used))
        shapes = []
        for shape in lod.blendshapes:
            idx = np.asarray(shape.point_indices, np.int64)
            keep = remap[idx] >= 0
            if keep.any():
                shapes.append(
                    BlendShape(shape.name, shape.offsets[keep], remap[idx[keep]].astype(np.int32), shape.group)
                )
        out.append(
            PartMesh(
                name,
                LodMesh(
                    name=lod.name,
                    points=lod.points[used],
                    faces=remap[faces].astype(np.int32),
                    uvs=lod.uvs[uv_used],
                    uv_faces=uv_remap[uv_faces].astype(np.int32),
                    joint_indices=lod.joint_indices[used],
                    joint_weights=lod.joint_weights[used],
                    normals=None if lod.normals is None else lod.normals[used],
                    blendshapes=shapes,
                    textures=dict(lod.textures),
                    face_parts={name: np.arange(len(faces), dtype=np.int32)},
                ),
                used,
            )
        )
    return out


def restrict_to_part(shapes: list[Any], lod: LodMesh, piece: PartMesh) -> list[Any]:
    """A LOD's written shapes (each with ``source``, ``offsets``, ``point_indices``) on one part's points.

    Shapes whose source does not reach the part are left out; the others keep only the part's
    points, renumbered into it. The whole list comes back unchanged when the part is the LOD.
    """
    import dataclasses

    if piece.mesh is lod:
        return shapes
    reach = {s.name for s in piece.mesh.blendshapes}
    remap = np.full(lod.n_points, -1, np.int64)
    remap[piece.source_points] = np.arange(len(piece.source_points))
    out = []
    for shape in shapes:
        if shape.source not in reach:
            continue
        idx = remap[np.asarray(shape.point_indices, np.int64)]
        keep = idx >= 0
        out.append(
            dataclasses.replace(
                shape, offsets=np.asarray(shape.offsets)[keep], point_indices=idx[keep].astype(np.int32)
            )
        )
    return out
