"""FLAME-style linear blend skinning of an `AvatarAsset` LOD, in numpy.

The reference deformation every exporter is checked against: blendshapes first (expression ψ,
the 36 pose-corrective features, any named extra weights), then 4-influence linear blend
skinning with the asset's skeleton. All points are in the asset frame (metres, Y up, face +Z)
and all matrices use the column-vector convention (``p' = M @ p``), like `pipeline.asset`.

Pose convention (FLAME): θ is (5, 3) axis-angle in radians, one row per joint in
``JOINT_NAMES`` order (root, neck, jaw, left_eye, right_eye). Each joint's rotation acts in the
joint's rest frame: ``local_j = rest_j @ R(θ_j)``. The pose feature is FLAME's
``flatten(R_j - I)`` over the four non-root joints (36 values, row-major per joint), the weight
of the ``pose_XX`` blendshapes.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from pipeline.asset import AvatarAsset, LodMesh, Skeleton
from pipeline.asset_names import EXPRESSION_NAMES, POSE_NAMES

N_JOINTS = 5
N_POSE_FEATURES = 36


def rodrigues(axis_angle: np.ndarray) -> np.ndarray:
    """Rotation matrices from axis-angle vectors (FLAME's ``batch_rodrigues``).

    Args:
        axis_angle: (..., 3) float, radians; the direction is the axis, the norm the angle.

    Returns:
        (..., 3, 3) float64 rotation matrices, column-vector convention (``v' = R @ v``).
    """
    r = np.asarray(axis_angle, dtype=np.float64)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    safe = np.where(angle < 1e-12, 1.0, angle)
    k = r / safe
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(kx)
    skew = np.stack([zero, -kz, ky, kz, zero, -kx, -ky, kx, zero], axis=-1).reshape(r.shape[:-1] + (3, 3))
    sin = np.sin(angle)[..., None]
    cos = np.cos(angle)[..., None]
    eye = np.broadcast_to(np.eye(3), skew.shape)
    return eye + sin * skew + (1.0 - cos) * (skew @ skew)


def _as_pose(theta: np.ndarray) -> np.ndarray:
    pose = np.asarray(theta, dtype=np.float64)
    if pose.shape == (N_JOINTS * 3,):
        pose = pose.reshape(N_JOINTS, 3)
    if pose.shape != (N_JOINTS, 3):
        raise ValueError(f"pose θ must have shape (5, 3) or (15,), got {pose.shape}")
    return pose


def pose_feature(theta: np.ndarray) -> np.ndarray:
    """FLAME's 36-d pose feature: ``flatten(R_j - I)`` for the four non-root joints.

    Args:
        theta: (5, 3) or (15,) float axis-angle pose, radians, FLAME joint order.

    Returns:
        (36,) float64; entries 9·(j−1) … 9·j−1 are joint j's ``R − I`` row by row.
    """
    rot = rodrigues(_as_pose(theta)[1:])
    return (rot - np.eye(3)).reshape(N_POSE_FEATURES)


def joint_local_transforms(skeleton: Skeleton, theta: np.ndarray) -> np.ndarray:
    """Parent-local joint transforms of the posed skeleton.

    Args:
        skeleton: the asset's skeleton (rest transforms are parent-local, column-vector).
        theta: (5, 3) or (15,) float axis-angle pose, radians.

    Returns:
        (J, 4, 4) float64 ``rest_j @ R(θ_j)`` (rotation in the joint's rest frame).
    """
    pose = _as_pose(theta)
    rot = np.tile(np.eye(4), (N_JOINTS, 1, 1))
    rot[:, :3, :3] = rodrigues(pose)
    return np.asarray(skeleton.rest_transforms, dtype=np.float64) @ rot


def joint_world_transforms(skeleton: Skeleton, theta: np.ndarray) -> np.ndarray:
    """World-space joint transforms of the posed skeleton (the kinematic chain).

    Args:
        skeleton: the asset's skeleton; parents must precede their children.
        theta: (5, 3) or (15,) float axis-angle pose, radians.

    Returns:
        (J, 4, 4) float64, asset frame, column-vector convention.
    """
    local = joint_local_transforms(skeleton, theta)
    world = np.empty_like(local)
    for j, parent in enumerate(np.asarray(skeleton.parents)):
        world[j] = local[j] if parent < 0 else world[int(parent)] @ local[j]
    return world


def skinning_transforms(skeleton: Skeleton, theta: np.ndarray) -> np.ndarray:
    """Bind-to-posed transforms ``world_j @ inv(bind_j)`` (FLAME's ``A``).

    Args:
        skeleton: the asset's skeleton with world-space bind transforms.
        theta: (5, 3) or (15,) float axis-angle pose, radians.

    Returns:
        (J, 4, 4) float64; the identity for every joint at the bind pose.
    """
    world = joint_world_transforms(skeleton, theta)
    return world @ np.linalg.inv(np.asarray(skeleton.bind_transforms, dtype=np.float64))


def flame_blendshape_weights(theta: np.ndarray | None = None, psi: np.ndarray | None = None) -> dict[str, float]:
    """Signed weights of the FLAME blendshape sets for one frame.

    Args:
        theta: (5, 3) or (15,) float axis-angle pose, radians, or None (no pose correctives).
        psi: (E,) float expression coefficients (E ≤ 50), or None.

    Returns:
        ``exp_XX`` → ψ_XX and ``pose_XX`` → pose feature XX (only the sets that were given).
    """
    weights: dict[str, float] = {}
    if psi is not None:
        coeffs = np.asarray(psi, dtype=np.float64).reshape(-1)
        if coeffs.shape[0] > len(EXPRESSION_NAMES):
            raise ValueError(f"ψ has {coeffs.shape[0]} entries, at most {len(EXPRESSION_NAMES)} expected")
        weights.update({EXPRESSION_NAMES[i]: float(c) for i, c in enumerate(coeffs)})
    if theta is not None:
        weights.update(dict(zip(POSE_NAMES, (float(x) for x in pose_feature(theta)), strict=True)))
    return weights


def apply_blendshapes(lod: LodMesh, weights: Mapping[str, float]) -> np.ndarray:
    """Bind-pose points plus the weighted sparse blendshape offsets.

    Args:
        lod: the mesh; names in ``weights`` that the LOD does not carry are ignored.
        weights: blendshape name → weight (offsets are the displacement at weight 1).

    Returns:
        (V, 3) float64 points, metres, asset frame, bind pose.
    """
    points = np.asarray(lod.points, dtype=np.float64).copy()
    for shape in lod.blendshapes:
        w = weights.get(shape.name, 0.0)
        if w != 0.0:
            np.add.at(points, shape.point_indices, w * np.asarray(shape.offsets, dtype=np.float64))
    return points


def linear_blend_skinning(
    points: np.ndarray, joint_indices: np.ndarray, joint_weights: np.ndarray, transforms: np.ndarray
) -> np.ndarray:
    """``p' = Σ_k w_k · (M_{j_k} @ p)`` for every point.

    Args:
        points: (V, 3) float points, metres, in the frame the transforms act on.
        joint_indices: (V, K) int joint index per influence.
        joint_weights: (V, K) float weight per influence (rows summing to 1).
        transforms: (J, 4, 4) float bind-to-posed transforms, column-vector convention.

    Returns:
        (V, 3) float64 skinned points.
    """
    pts = np.asarray(points, dtype=np.float64)
    mats = np.asarray(transforms, dtype=np.float64)
    blended = np.einsum("vk,vkij->vij", np.asarray(joint_weights, np.float64), mats[np.asarray(joint_indices)])
    return np.einsum("vij,vj->vi", blended[:, :3, :3], pts) + blended[:, :3, 3]


def skin_lod(
    lod: LodMesh,
    skeleton: Skeleton,
    theta: np.ndarray | None = None,
    psi: np.ndarray | None = None,
    extra_weights: Mapping[str, float] | None = None,
) -> np.ndarray:
    """Deform one LOD as FLAME does: blendshapes (ψ, pose features, extras), then LBS.

    Args:
        lod: the mesh with its 4-influence skin weights and sparse blendshapes.
        skeleton: the asset's skeleton.
        theta: (5, 3) or (15,) float axis-angle pose, radians; None is the zero (bind) pose.
        psi: (E,) float expression coefficients, E ≤ 50; None is neutral.
        extra_weights: further blendshape name → weight (e.g. ARKit shapes), added last.

    Returns:
        (V, 3) float64 deformed points, metres, asset frame.
    """
    pose = np.zeros((N_JOINTS, 3)) if theta is None else _as_pose(theta)
    weights = flame_blendshape_weights(pose, psi)
    for name, w in (extra_weights or {}).items():
        weights[name] = weights.get(name, 0.0) + float(w)
    shaped = apply_blendshapes(lod, weights)
    return linear_blend_skinning(shaped, lod.joint_indices, lod.joint_weights, skinning_transforms(skeleton, pose))


def skin_asset(
    asset: AvatarAsset, lod_index: int = 0, theta: np.ndarray | None = None, psi: np.ndarray | None = None
) -> np.ndarray:
    """`skin_lod` on ``asset.lods[lod_index]`` with the asset's skeleton.

    Returns:
        (V, 3) float64 deformed points, metres, asset frame.
    """
    return skin_lod(asset.lods[lod_index], asset.skeleton, theta, psi)
