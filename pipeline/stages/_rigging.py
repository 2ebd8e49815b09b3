"""The rig steps shared by the ``bake`` and ``rig`` stages: C(D(x, β)) at LOD vertices, eyes rigid by part.

The ``bake`` stage needs a LOD's bind points (the normal map is relative to the asset's own
normals); the ``rig`` stage needs the whole rig. Both evaluate C through `lod_bases`, so the bind
points agree bit for bit. Frames: LOD vertices in the model frame in, the asset frame (metres,
Y up, face +Z) out.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pipeline.asset import RigMaps, Skeleton
from pipeline.build.fields import AvatarFields
from pipeline.geometry.lod import LodLevel
from pipeline.geometry.rig import (
    LearnedBases,
    LodRig,
    TemplateSkin,
    bind_points,
    blend_template_weights,
    evaluate_bases,
    mouth_template_skin,
    rig_lod,
    skeleton_from_joints,
)

if TYPE_CHECKING:
    from pipeline.model.head_model import HeadModel

EYE_JOINTS = {"left_eye": 3, "right_eye": 4}


def rigid_joints(level: LodLevel) -> np.ndarray:
    """(V,) int64 eye joint of each eyeball vertex of a LOD (by its part), -1 elsewhere."""
    out = np.full(level.n_points, -1, np.int64)
    for part, faces in level.part_faces().items():
        if part in EYE_JOINTS:
            out[np.unique(level.faces[faces])] = EYE_JOINTS[part]
    return out


def eye_joints_at_eyeballs(fields: AvatarFields, points: np.ndarray, rigid: np.ndarray | None) -> np.ndarray:
    """J(β) (5, 3) metres, asset frame, with each eye joint moved to its explicit eyeball's centre.

    The parts composer seats an eyeball behind the lids, up to about a centimetre from FLAME's eye
    joint; at the joint an eye rotation would swing the eyeball around it instead of turning it
    in place. The centre is the middle of the eyeball's bounding box at ``points`` (a LOD's
    vertices, model frame; ``rigid`` from `rigid_joints`). Without eyeballs J(β) is unchanged.
    """
    joints = np.asarray(fields.joints, np.float64).copy()
    if rigid is None:
        return joints
    for joint in EYE_JOINTS.values():
        ball = np.asarray(points, np.float64)[rigid == joint]
        if len(ball):
            centre = 0.5 * (ball.min(axis=0) + ball.max(axis=0))
            joints[joint] = np.asarray(fields.frame.to_metres(centre), np.float64)
    return joints


def mouth_skin(fields: AvatarFields, head: HeadModel) -> TemplateSkin | None:
    """The head model's mouth in the avatar's canonical pose and β (metres), for ``rig.mouth_weights: template``."""
    vertices = np.asarray(fields.frame.to_metres(np.asarray(fields.flame_vertices, np.float64)), np.float64)
    return mouth_template_skin(vertices, head.faces, head.weights, head.landmarks)


def lod_bases(
    fields: AvatarFields,
    points: np.ndarray,
    chunk: int,
    rigid: np.ndarray | None = None,
    mouth: TemplateSkin | None = None,
) -> tuple[np.ndarray, LearnedBases]:
    """C(D(x, β)) at a LOD's vertices.

    Args:
        fields: the avatar's fields.
        points: (V, 3) float LOD vertices, model frame.
        chunk: points per network call.
        rigid: (V,) `rigid_joints`, or None.
        mouth: the template's mouth (`mouth_skin`): C's weights are blended towards its own there
            (`pipeline.geometry.rig.blend_template_weights`); None keeps C's weights.

    Returns:
        (V, 3) float64 the vertices in metres (asset frame) and the bases there (metres).
    """
    frame = fields.frame
    bases = evaluate_bases(fields.bases, points, frame.scale, chunk)
    canonical_m = np.asarray(frame.to_metres(np.asarray(points, dtype=np.float64)), dtype=np.float64)
    if mouth is not None:
        bases.weights = blend_template_weights(canonical_m, bases.weights, mouth)[0]
    if rigid is not None and (rigid >= 0).any():  # eyeballs: weight 1 on their eye joint, no shapes
        sel = np.nonzero(rigid >= 0)[0]
        bases.weights[sel] = 0.0
        bases.weights[sel, rigid[sel]] = 1.0
        bases.expression[sel] = 0.0
        bases.pose[sel] = 0.0
    return canonical_m, bases


def lod_bind_points(
    fields: AvatarFields, points: np.ndarray, chunk: int, rigid: np.ndarray | None = None
) -> np.ndarray:
    """(V, 3) float32 a LOD's bind points in metres: exactly `LodRig.points` of `rig_lods`."""
    canonical_m, bases = lod_bases(fields, points, chunk, rigid)
    return bind_points(canonical_m, bases).astype(np.float32)


def rig_lods(
    fields: AvatarFields,
    lod_points: list[np.ndarray],
    chunk: int,
    rig_maps: RigMaps | None,
    rigid: list[np.ndarray] | None = None,
    mouth: TemplateSkin | None = None,
) -> tuple[Skeleton, list[LodRig]]:
    """Step 4: the skeleton at J(β), eyes at the eyeballs' centres; per LOD skin weights, bind points, blendshapes.

    Args:
        fields: the avatar's fields (bases, rest joints).
        lod_points: (V_k, 3) float vertices of each LOD, model frame.
        chunk: points per network call.
        rig_maps: ARKit maps (None: no ARKit shapes).
        rigid: per LOD, `rigid_joints` (eyeball vertices on their eye joint), or None.
        mouth: the template's mouth whose weights C's are blended towards (`mouth_skin`), or None.

    Returns:
        The `Skeleton` and one `LodRig` per LOD (asset frame, metres).
    """
    skeleton = skeleton_from_joints(eye_joints_at_eyeballs(fields, lod_points[0], None if rigid is None else rigid[0]))
    rigs = []
    for k, points in enumerate(lod_points):
        canonical_m, bases = lod_bases(fields, points, chunk, None if rigid is None else rigid[k], mouth)
        rigs.append(rig_lod(canonical_m, bases, skeleton, rig_maps))
    return skeleton, rigs
