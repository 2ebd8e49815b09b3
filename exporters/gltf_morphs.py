"""Morph targets and animation curves for the glTF exporter.

The weight modes and the ``_pos``/``_neg`` split come from `exporters.usd.blendshape_split` (the
same scales as the USD file's ``ganhead:blendshapeScales``: the signed source coefficient that
weight 1 of a target stands for, negative on ``_neg`` targets). The pose convention is the
reference skinning's (`pipeline.geometry.skinning`): ``pose`` (T, 15) axis-angle radians for
root, neck, jaw, left_eye, right_eye; a joint's local transform is ``rest_j @ R(θ_j)``; the
``pose_XX`` weights are FLAME's pose feature ``flatten(R_j - I)`` of the four non-root joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exporters.usd.blendshape_split import WEIGHT_MODES, export_shapes, split_scales, split_weights
from pipeline.asset import BlendShape, RigMaps, Skeleton
from pipeline.asset_names import EXPRESSION_NAMES, POSE_NAMES
from pipeline.errors import UserError
from pipeline.geometry.skinning import pose_feature, rodrigues


@dataclass(frozen=True)
class MorphTarget:
    """One glTF morph target.

    Attributes:
        name: target name written to ``mesh.extras.targetNames`` (``exp_03_pos``, ``jawOpen``).
        source: the asset blendshape it comes from (``exp_03``).
        scale: the signed source weight that target weight 1 stands for (1 when unsplit).
        offsets: (K, 3) float32 metres, asset frame, the displacement at target weight 1.
        point_indices: (K,) int32 indices into the LOD's points.
    """

    name: str
    source: str
    scale: float
    offsets: np.ndarray
    point_indices: np.ndarray


def source_weights(shapes: list[BlendShape], pose: np.ndarray, expression: np.ndarray) -> dict[str, np.ndarray]:
    """Signed FLAME weight curves of the LOD's ``exp_XX`` and ``pose_XX`` shapes.

    Args:
        shapes: the LOD's blendshapes.
        pose: (T, 15) float axis-angle radians.
        expression: (T, E) float ψ, E ≤ 50 (missing columns are 0).

    Returns:
        shape name → (T,) float64 weights; shapes of other sets (ARKit) are absent (weight 0).
    """
    features = np.stack([pose_feature(p) for p in pose]) if len(pose) else np.zeros((0, 36))
    curves: dict[str, np.ndarray] = {}
    for shape in shapes:
        if shape.name in EXPRESSION_NAMES:
            col = EXPRESSION_NAMES.index(shape.name)
            curves[shape.name] = expression[:, col] if col < expression.shape[1] else np.zeros(len(pose))
        elif shape.name in POSE_NAMES:
            curves[shape.name] = features[:, POSE_NAMES.index(shape.name)]
    return curves


def plan_targets(
    shapes: list[BlendShape],
    mode: str,
    rig_maps: RigMaps | None = None,
    curves: dict[str, np.ndarray] | None = None,
) -> list[MorphTarget]:
    """The glTF morph targets of a LOD in weight mode ``mode``.

    Args:
        shapes: the LOD's blendshapes, in export order.
        mode: ``split`` or ``signed``.
        rig_maps: the asset's ARKit maps; split scales cover what ARKit weights can reach.
        curves: `source_weights` of the animation, if any; split scales cover them too, so every
            animated target weight lies in [0, 1].

    Returns:
        Targets in order; in split mode ``_pos`` precedes ``_neg`` of the same shape.

    Raises:
        UserError: unknown mode.
    """
    if mode not in WEIGHT_MODES:
        raise UserError(f"blendshape_weights: expected one of {', '.join(WEIGHT_MODES)}, got {mode!r}")
    scales = split_scales(shapes, rig_maps, curves) if mode == "split" else None
    return [
        MorphTarget(s.name, s.source, float(s.scale), s.offsets, s.point_indices)
        for s in export_shapes(shapes, mode, scales)
    ]


def target_weights(targets: list[MorphTarget], curves: dict[str, np.ndarray], n_frames: int) -> np.ndarray:
    """Per-frame target weights from signed source curves.

    Args:
        targets: from `plan_targets`.
        curves: `source_weights` (shape name → (T,) signed weights).
        n_frames: T.

    Returns:
        (T, len(targets)) float32; split targets get ``max(w / scale, 0)``.
    """
    if not curves:
        return np.zeros((n_frames, len(targets)), dtype=np.float32)
    weights = split_weights(curves, [t.name for t in targets], [t.source for t in targets], [t.scale for t in targets])
    return weights.astype(np.float32)


def matrix_to_quaternion(m: np.ndarray) -> np.ndarray:
    """(x, y, z, w) unit quaternion, w >= 0, of a 3x3 rotation matrix (column-vector convention)."""
    m = np.asarray(m, dtype=np.float64)
    tr = float(np.trace(m))
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    out = np.asarray(q)
    if out[3] < 0:
        out = -out
    return out / np.linalg.norm(out)


def joint_rotation_curves(skeleton: Skeleton, pose: np.ndarray) -> np.ndarray:
    """Local rotation of every joint per frame, as glTF node rotations.

    Args:
        skeleton: the asset skeleton (parent-local rest transforms without scale).
        pose: (T, 15) float axis-angle radians.

    Returns:
        (J, T, 4) float32 (x, y, z, w) unit quaternions of ``rest_rot_j @ R(θ_j)``, sign-continuous
        along T so that glTF's slerp takes the short way between keys.
    """
    rest = np.asarray(skeleton.rest_transforms, dtype=np.float64)[:, :3, :3]
    rest = rest / np.linalg.norm(rest, axis=1, keepdims=True)
    rot = rodrigues(np.asarray(pose, dtype=np.float64).reshape(len(pose), -1, 3))  # (T, J, 3, 3)
    out = np.empty((rest.shape[0], len(pose), 4))
    for j in range(rest.shape[0]):
        for t in range(len(pose)):
            q = matrix_to_quaternion(rest[j] @ rot[t, j])
            if t and np.dot(q, out[j, t - 1]) < 0.0:
                q = -q
            out[j, t] = q
    return out.astype(np.float32)
