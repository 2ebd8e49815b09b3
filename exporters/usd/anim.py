"""SkelAnimation from a FLAME sequence: joint rotations from θ, blendshape weights from ψ and R − I.

Per frame ``f`` (time code ``start + f``): each joint's local rotation is ``rest_rot · R(θ_j)``
(as quatf), translations are the rest translations (static), scales 1; blendshape weights are
ψ for ``exp_XX`` and FLAME's pose feature for ``pose_XX``, mapped to the written shapes
(``_pos``/``_neg`` in split mode) with their scales.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdSkel, Vt
from scipy.spatial.transform import Rotation

from exporters.usd.blendshape_split import split_weights
from pipeline.animation.sequence import FlameSequence
from pipeline.asset_names import EXPRESSION_NAMES, POSE_NAMES
from pipeline.errors import UserError
from pipeline.geometry.skinning import pose_feature, rodrigues

SPLIT_TOLERANCE = 1e-6


def source_weights(sequence: FlameSequence) -> dict[str, np.ndarray]:
    """Signed per-frame weights of the FLAME sets.

    Returns:
        ``exp_XX`` → (T,) ψ_XX and ``pose_XX`` → (T,) pose feature XX, float64.
    """
    features = np.stack([pose_feature(sequence.theta(f)) for f in range(sequence.n_frames)])
    out = {name: sequence.expression[:, i] for i, name in enumerate(EXPRESSION_NAMES)}
    out.update({name: features[:, i] for i, name in enumerate(POSE_NAMES)})
    return out


def joint_local_rotations(rest_transforms: np.ndarray, sequence: FlameSequence) -> np.ndarray:
    """(T, J, 4) float64 quaternions (w, x, y, z) of ``rest_rot · R(θ_j)`` per frame and joint.

    Args:
        rest_transforms: (J, 4, 4) parent-local rest transforms, column-vector convention, rigid.
        sequence: the animation.
    """
    rest_rot = np.asarray(rest_transforms, dtype=np.float64)[:, :3, :3]
    rots = rest_rot[None] @ rodrigues(sequence.pose.reshape(-1, 5, 3))
    xyzw = Rotation.from_matrix(rots.reshape(-1, 3, 3)).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1).reshape(rots.shape[0], rots.shape[1], 4)


def write_skel_animation(
    stage: Usd.Stage,
    anim_path: Sdf.Path,
    joints: Sequence[str],
    rest_transforms: np.ndarray,
    sequence: FlameSequence,
    shape_names: Sequence[str],
    shape_sources: Sequence[str],
    shape_scales: Sequence[float],
    weight_mode: str,
    start: float = 1.0,
    where: str = "animation",
) -> UsdSkel.Animation:
    """Define a SkelAnimation that plays ``sequence`` on the skeleton and its blendshapes.

    Args:
        stage: the stage (also gets start/end time codes and the frame rate).
        anim_path: prim path, e.g. ``/<AssetId>/Skel/Anim``.
        joints: the Skeleton's joint paths, in order.
        rest_transforms: (J, 4, 4) parent-local rest transforms, column-vector convention.
        sequence: θ, ψ and fps.
        shape_names: written blendshape names on the mesh (``skel:blendShapes``).
        shape_sources: their AvatarAsset source names (``exp_03`` for ``exp_03_pos``).
        shape_scales: their scales (``ganhead:blendshapeScales``).
        weight_mode: ``split`` (weights must stay in [0, 1]) or ``signed``.
        start: time code of frame 0.
        where: name of the sequence for error messages.

    Returns:
        the SkelAnimation.
    """
    rest = np.asarray(rest_transforms, dtype=np.float64)
    if rest.shape != (len(joints), 4, 4) or len(joints) != 5:
        raise UserError(f"{where}: the skeleton must have the 5 FLAME joints, got {len(joints)}")
    src = source_weights(sequence)
    animated = [i for i, s in enumerate(shape_sources) if s in src]
    names = [shape_names[i] for i in animated]
    weights = split_weights(
        src, names, [shape_sources[i] for i in animated], [float(shape_scales[i]) for i in animated]
    )
    if weight_mode == "split" and weights.size:
        worst = np.unravel_index(np.argmax(weights), weights.shape)
        if weights[worst] > 1.0 + SPLIT_TOLERANCE:
            frame, col = int(worst[0]), int(worst[1])
            i = animated[col]
            raise UserError(
                f"{where}: frame {frame}: {shape_sources[i]} = {weights[worst] * shape_scales[i]:.4g} needs weight "
                f"{weights[worst]:.4g} > 1 on {shape_names[i]} (scale {shape_scales[i]:g}); re-export the asset "
                "with this animation (export_usd(animation=...)) or with blendshape_weights='signed'"
            )
        weights = np.clip(weights, 0.0, 1.0)

    anim = UsdSkel.Animation.Define(stage, anim_path)
    anim.CreateJointsAttr(Vt.TokenArray(list(joints)))
    anim.CreateTranslationsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(rest[:, :3, 3], dtype=np.float32)))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1.0, 1.0, 1.0)] * len(joints)))
    anim.CreateBlendShapesAttr(Vt.TokenArray(names))
    rotations = anim.CreateRotationsAttr()
    blend = anim.CreateBlendShapeWeightsAttr()
    quats = joint_local_rotations(rest, sequence).astype(np.float32)
    for f in range(sequence.n_frames):
        t = Usd.TimeCode(start + f)
        rotations.Set(Vt.QuatfArray([Gf.Quatf(float(q[0]), Gf.Vec3f(*map(float, q[1:]))) for q in quats[f]]), t)
        blend.Set(Vt.FloatArray.FromNumpy(np.ascontiguousarray(weights[f], dtype=np.float32)), t)

    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(start + sequence.n_frames - 1)
    stage.SetTimeCodesPerSecond(sequence.fps)
    stage.SetFramesPerSecond(sequence.fps)
    return anim


def bind_animation(skeleton_prim: Usd.Prim, anim_path: Sdf.Path) -> None:
    """Apply SkelBindingAPI to the Skeleton and point ``skel:animationSource`` at the animation."""
    UsdSkel.BindingAPI.Apply(skeleton_prim).CreateAnimationSourceRel().SetTargets([anim_path])
