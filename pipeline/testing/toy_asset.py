"""A small, fully rigged `AvatarAsset` for tests and benchmarks of the exporters and validator.

An ellipsoid "head" (icosphere) with the FLAME joint layout, 4-influence skin weights, a few
sparse expression and pose blendshapes, spherical UVs and two tiny textures. It has no meaning as
a face; it exists so that exporters and rules can be exercised without the model or the head data.
Frame: metres, Y up, face towards +Z (the asset frame of `pipeline.asset`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from pipeline.asset import (
    INFLUENCES,
    JOINT_NAMES,
    JOINT_PARENTS,
    AvatarAsset,
    BlendShape,
    LodMesh,
    RigMaps,
    Skeleton,
)

# Joint positions in metres, asset frame: neck base at the origin, head above, jaw forward-down.
TOY_JOINTS = np.array([[0.0, 0.0, 0.0], [0.0, 0.06, 0.0], [0.0, 0.09, 0.03], [0.032, 0.13, 0.07], [-0.032, 0.13, 0.07]])


def _translation(t: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = t
    return m


def toy_skeleton() -> Skeleton:
    """The toy skeleton: identity rotations, joints at `TOY_JOINTS`."""
    bind = np.stack([_translation(j) for j in TOY_JOINTS])
    rest = np.stack(
        [_translation(j - (TOY_JOINTS[p] if p >= 0 else 0.0)) for j, p in zip(TOY_JOINTS, JOINT_PARENTS, strict=True)]
    )
    return Skeleton(JOINT_NAMES, np.array(JOINT_PARENTS), bind, rest)


def _skin_weights(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dist = np.linalg.norm(points[:, None, :] - TOY_JOINTS[None], axis=2)
    raw = np.exp(-((dist / 0.04) ** 2))
    raw[:, 2] *= points[:, 1] < 0.1  # the jaw only pulls the lower half
    raw += 1e-6
    order = np.argsort(-raw, axis=1)[:, :INFLUENCES]
    weights = np.take_along_axis(raw, order, axis=1)
    weights /= weights.sum(axis=1, keepdims=True)
    return order.astype(np.int32), weights.astype(np.float32)


def _bump_shape(points: np.ndarray, name: str, centre, direction, radius: float, group: str) -> BlendShape:
    d = np.linalg.norm(points - np.asarray(centre), axis=1)
    falloff = np.exp(-((d / radius) ** 2))
    idx = np.nonzero(falloff > 1e-3)[0].astype(np.int32)
    offsets = (falloff[idx, None] * np.asarray(direction)[None]).astype(np.float32)
    return BlendShape(name, offsets, idx, group)


def _write_texture(path: Path, rgb: tuple[int, int, int], size: int, ripple: bool = False) -> Path:
    """A ``size``² PNG of one colour; ``ripple`` tilts the normals of the right half a little (a real normal map)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    img = Image.new("RGB", (size, size), rgb)
    if ripple:
        img.paste((150, 128, 245), (size // 2, 0, size, size))
    img.save(path)
    return path


def toy_lod(name: str, subdivisions: int, texture_dir: Path, n_expression: int = 3) -> LodMesh:
    """One toy LOD: an icosphere with ``10 * 4**subdivisions + 2`` points."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    unit = np.asarray(sphere.vertices)
    points = (unit * np.array([0.075, 0.1, 0.09]) + np.array([0.0, 0.1, 0.02])).astype(np.float32)
    faces = np.asarray(sphere.faces, dtype=np.int32)
    u = 0.5 + np.arctan2(unit[:, 0], unit[:, 2]) / (2 * np.pi)
    v = 0.5 + np.arcsin(np.clip(unit[:, 1], -1, 1)) / np.pi
    uvs = np.clip(np.stack([u, v], axis=1), 0.0, 1.0).astype(np.float32)
    ji, jw = _skin_weights(points)
    shapes = [
        _bump_shape(points, f"exp_{k:02d}", (0.03 * (k - 1), 0.07, 0.1), (0.0, 0.004, 0.002), 0.03, "expression")
        for k in range(n_expression)
    ]
    shapes.append(_bump_shape(points, "pose_00", (0.0, 0.05, 0.09), (0.0, -0.003, 0.0), 0.03, "pose"))
    shapes.append(_bump_shape(points, "jawOpen", (0.0, 0.04, 0.09), (0.0, -0.01, 0.0), 0.03, "arkit"))
    normals = (unit / np.linalg.norm(unit, axis=1, keepdims=True)).astype(np.float32)
    textures = {
        "albedo": _write_texture(texture_dir / f"{name}_albedo.png", (200, 150, 130), 16),
        "normal": _write_texture(texture_dir / f"{name}_normal.png", (128, 128, 255), 16, ripple=True),
    }
    return LodMesh(
        name=name,
        points=points,
        faces=faces,
        uvs=uvs,
        uv_faces=faces.copy(),
        joint_indices=ji,
        joint_weights=jw,
        normals=normals,
        blendshapes=shapes,
        textures=textures,
        face_parts={"skin": np.arange(len(faces), dtype=np.int32)},
    )


def toy_rig_maps(n_expression: int = 50) -> RigMaps:
    """ARKit maps in which only ``jawOpen`` (jaw 0.3 rad) and ``mouthSmileLeft`` (ψ_0) do anything."""
    from pipeline.asset_names import ARKIT_NAMES

    to_expr = np.zeros((len(ARKIT_NAMES), n_expression), np.float32)
    to_pose = np.zeros((len(ARKIT_NAMES), 15), np.float32)
    to_pose[ARKIT_NAMES.index("jawOpen"), 6] = 0.3
    to_expr[ARKIT_NAMES.index("mouthSmileLeft"), 0] = 1.0
    return RigMaps(ARKIT_NAMES, to_expr, to_pose)


def toy_asset(texture_dir: Path, asset_id: str = "toy", lod_subdivisions: tuple[int, ...] = (3, 2)) -> AvatarAsset:
    """A complete toy asset with one LOD per entry of ``lod_subdivisions`` (finest first)."""
    lods = [toy_lod(f"lod{i}", s, Path(texture_dir)) for i, s in enumerate(lod_subdivisions)]
    return AvatarAsset(
        asset_id=asset_id,
        lods=lods,
        skeleton=toy_skeleton(),
        rig_maps=toy_rig_maps(),
        metadata={
            "source": "toy",
            "seed": 0,
            "latent_hash": "0" * 16,
            "betas": [0.0] * 4,
            "model_hash": "toy",
        },
    )
