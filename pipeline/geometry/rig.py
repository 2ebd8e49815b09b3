"""Rig data at LOD vertices from GANHead's learned bases, and the skeleton J(β).

The bases enter as a callable ``bases(points) -> (W, E, P)``: points (N, 3) float32 in the
**model frame** (canonical-with-β, FLAME ×6; the callable applies C(D(x, β))), W (N, 5) LBS
weights, E (N, 3, 50) expression bases and P (N, 36, 3) pose-corrective bases in model-frame
units per coefficient (docs/model.md §2.6, §3.1). Everything returned here is
in the **asset frame** (metres, Y up, face +Z): offsets are divided by the frame scale (6).

Conventions (those of `pipeline.geometry.skinning`, which the exporters and the validator check):

- the bind pose is GANHead's canonical pose θ_c (jaw open 0.2 rad, ψ = 0): ``bind_transforms``
  are the joints' world transforms at θ_c; ``rest_transforms`` are FLAME's zero pose (pure
  translations ``J_j − J_parent``), so an animation's θ is FLAME's θ (``local = rest · R(θ_j)``)
  and θ = θ_c reproduces the canonical mesh;
- the ``pose_XX`` shapes are weighted by FLAME's feature f(θ) while GANHead adds
  Pᵀ(f(θ) − f(θ_c)); the bind points are therefore ``x_c − Pᵀ f(θ_c)``, which makes the asset's
  deformation equal GANHead's at every θ (up to LBS blending the transforms rather than their
  inverses, the usual skinning approximation);
- ARKit shapes (for consumers that only drive blendshapes, skeleton at rest θ = 0): unit ``i``
  with ψ_i = arkit_to_expression[i] and θ_i = arkit_to_pose[i] is baked so that skinning the
  shaped mesh at rest gives the asset deformed at (θ_i, ψ_i): ``s_i = M_0⁻¹ LBS_θi(…) − p``, with
  M_0 each vertex's blended rest transform; pure expression units reduce to E ψ_i.

Pure numpy; no I/O, no torch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.asset import JOINT_NAMES, BlendShape, RigMaps, Skeleton
from pipeline.asset_names import EXPRESSION_NAMES, POSE_NAMES
from pipeline.geometry.attributes import SPARSE_THRESHOLD, sparse_shape, top_influences
from pipeline.geometry.skinning import (
    joint_world_transforms,
    linear_blend_skinning,
    pose_feature,
    skinning_transforms,
)

BasesFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]

N_JOINTS = len(JOINT_NAMES)
N_EXPRESSION = 50
N_POSE_FEATURES = 36
CANONICAL_JAW = 0.2  # radians about x (GANHead's canonical pose; `pipeline.model.flame.CANONICAL_JAW`)


def canonical_pose() -> np.ndarray:
    """(5, 3) float64 GANHead's canonical pose: zero except the jaw opened 0.2 rad about x."""
    pose = np.zeros((N_JOINTS, 3))
    pose[2, 0] = CANONICAL_JAW
    return pose


@dataclass
class LearnedBases:
    """C's output at some points, in the asset's units.

    Attributes:
        weights: (V, 5) float64 LBS weights (softmax, rows sum to 1).
        expression: (V, 3, 50) float64 metres per unit ψ_k (``[:, :, k]`` is shape ``exp_k``).
        pose: (V, 36, 3) float64 metres per unit pose feature (``[:, i, :]`` is ``pose_i``).
    """

    weights: np.ndarray
    expression: np.ndarray
    pose: np.ndarray


def evaluate_bases(bases: BasesFn, points: np.ndarray, scale: float, chunk: int = 65_536) -> LearnedBases:
    """Evaluate the bases callable in chunks and convert model-frame offsets to metres.

    Args:
        bases: (M, 3) float32 model-frame points → W (M, 5), E (M, 3, 50), P (M, 36, 3).
        points: (V, 3) float model-frame points (e.g. the LOD's canonical vertices).
        scale: model units per metre (`ModelFrame.scale`, 6).
        chunk: points per call.

    Returns:
        `LearnedBases` in metres.

    Raises:
        ValueError: wrong shapes or non-finite values from the callable.
    """
    pts = np.ascontiguousarray(points, dtype=np.float32)
    n = pts.shape[0]
    w = np.empty((n, N_JOINTS))
    e = np.empty((n, 3, N_EXPRESSION))
    p = np.empty((n, N_POSE_FEATURES, 3))
    for s in range(0, n, max(int(chunk), 1)):
        part = pts[s : s + chunk]
        bw, be, bp = (np.asarray(x, dtype=np.float64) for x in bases(part))
        m = part.shape[0]
        if bw.shape != (m, N_JOINTS) or be.shape != (m, 3, N_EXPRESSION) or bp.shape != (m, N_POSE_FEATURES, 3):
            raise ValueError(
                f"bases returned W {bw.shape}, E {be.shape}, P {bp.shape} for {m} points; "
                f"expected ({m}, 5), ({m}, 3, 50), ({m}, 36, 3)"
            )
        w[s : s + m], e[s : s + m], p[s : s + m] = bw, be, bp
    for name, arr in (("W", w), ("E", e), ("P", p)):
        if not np.isfinite(arr).all():
            raise ValueError(f"bases returned non-finite {name}")
    return LearnedBases(weights=w, expression=e / float(scale), pose=p / float(scale))


def skeleton_from_joints(joints: np.ndarray, pose: np.ndarray | None = None) -> Skeleton:
    """The FLAME skeleton at J(β), bound in ``pose`` (default: the canonical pose).

    Args:
        joints: (5, 3) float rest joint positions J(β), metres, asset frame (FLAME zero pose).
        pose: (5, 3) float bind pose θ, axis-angle radians; None = `canonical_pose`.

    Returns:
        `Skeleton` with rest transforms = FLAME's zero pose (translations J_j − J_parent) and
        bind transforms = world transforms at ``pose``.
    """
    j = np.asarray(joints, dtype=np.float64).reshape(N_JOINTS, 3)
    parents = np.array([-1, 0, 1, 1, 1], dtype=np.int64)
    rest = np.tile(np.eye(4), (N_JOINTS, 1, 1))
    rest[0, :3, 3] = j[0]
    rest[1:, :3, 3] = j[1:] - j[parents[1:]]
    zero_bind = np.tile(np.eye(4), (N_JOINTS, 1, 1))
    zero_bind[:, :3, 3] = j
    tmp = Skeleton(JOINT_NAMES, parents, zero_bind, rest)
    bind = joint_world_transforms(tmp, canonical_pose() if pose is None else pose)
    return Skeleton(JOINT_NAMES, parents.copy(), bind, rest)


def bind_points(canonical_points: np.ndarray, bases: LearnedBases, pose: np.ndarray | None = None) -> np.ndarray:
    """The asset's bind points ``x_c − Pᵀ f(θ_c)``, so that θ = θ_c reproduces the canonical mesh.

    Args:
        canonical_points: (V, 3) float canonical vertices, metres, asset frame.
        bases: the bases at those vertices (metres).
        pose: (5, 3) bind pose; None = `canonical_pose`.

    Returns:
        (V, 3) float64 points, metres.
    """
    feature = pose_feature(canonical_pose() if pose is None else pose)
    return np.asarray(canonical_points, dtype=np.float64) - np.einsum("vik,i->vk", bases.pose, feature)


def _blended(joint_indices: np.ndarray, joint_weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """(V, 4, 4) per-vertex Σ_k w_k M_{j_k}."""
    mats = np.asarray(transforms, dtype=np.float64)[np.asarray(joint_indices)]
    return np.einsum("vk,vkij->vij", np.asarray(joint_weights, dtype=np.float64), mats)


def arkit_offsets(
    points: np.ndarray,
    joint_indices: np.ndarray,
    joint_weights: np.ndarray,
    bases: LearnedBases,
    skeleton: Skeleton,
    rig_maps: RigMaps,
) -> list[np.ndarray]:
    """The ARKit units as bind-space offsets for skinning at rest (θ = 0).

    Args:
        points: (V, 3) float bind points (`bind_points`), metres.
        joint_indices: (V, 4) int influences.
        joint_weights: (V, 4) float weights.
        bases: the bases at the vertices (metres).
        skeleton: the asset's skeleton (`skeleton_from_joints`).
        rig_maps: ARKit → (ψ, θ) maps.

    Returns:
        One (V, 3) float64 offset array per ARKit name, in ``rig_maps.arkit_names`` order.
    """
    p = np.asarray(points, dtype=np.float64)
    to_expr = np.asarray(rig_maps.arkit_to_expression, dtype=np.float64)
    to_pose = np.asarray(rig_maps.arkit_to_pose, dtype=np.float64)
    n_e = min(to_expr.shape[1], N_EXPRESSION)
    rest_inv = None
    out = []
    for i in range(len(rig_maps.arkit_names)):
        expr = bases.expression[:, :, :n_e] @ to_expr[i, :n_e]
        theta = to_pose[i].reshape(N_JOINTS, 3)
        if not np.any(theta != 0.0):
            out.append(expr)
            continue
        if rest_inv is None:
            rest = _blended(joint_indices, joint_weights, skinning_transforms(skeleton, np.zeros((N_JOINTS, 3))))
            rest_inv = np.linalg.inv(rest)
        shaped = p + expr + np.einsum("vik,i->vk", bases.pose, pose_feature(theta))
        moved = linear_blend_skinning(shaped, joint_indices, joint_weights, skinning_transforms(skeleton, theta))
        back = np.einsum("vij,vj->vi", rest_inv[:, :3, :3], moved) + rest_inv[:, :3, 3]
        out.append(back - p)
    return out


MOUTH_LANDMARKS = ("upper_lip", "lower_lip", "mouth_left", "mouth_right")
MOUTH_REGION_M = (0.025, 0.040)  # template vertices this far from the mouth's centre: fully, then not at all
MOUTH_REACH_M = (0.006, 0.010)  # points this far from the template's skin: fully, then not at all


@dataclass(frozen=True)
class TemplateSkin:
    """The head model's template where its own skin weights replace C's (the mouth), asset frame.

    Attributes:
        vertices: (V, 3) float64 the template in the avatar's canonical pose and β, metres.
        faces: (F, 3) int64 its triangles.
        weights: (V, 5) float64 the head model's own LBS weights (rows sum to 1).
        region: (V,) float64 in [0, 1]: how much each vertex's weights are taken (1 around the lips).
    """

    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    region: np.ndarray


def mouth_template_skin(
    vertices: np.ndarray,
    faces: np.ndarray,
    weights: np.ndarray,
    landmarks: dict[str, int],
    region_m: tuple[float, float] = MOUTH_REGION_M,
) -> TemplateSkin | None:
    """`TemplateSkin` of the template's mouth: 1 within ``region_m[0]`` of the centre of its lip and
    mouth-corner landmarks, falling linearly to 0 at ``region_m[1]`` (lips, mouth corners, the skin
    between lips and nose and above the chin).

    Args:
        vertices: (V, 3) float template vertices in the avatar's canonical pose, metres.
        faces: (F, 3) int triangles.
        weights: (V, 5) float the head model's LBS weights.
        landmarks: name → vertex index; needs `MOUTH_LANDMARKS`.
        region_m: inner and outer radius, metres.

    Returns:
        The `TemplateSkin`, or None when a mouth landmark is missing (a head model without them).
    """
    if any(name not in landmarks for name in MOUTH_LANDMARKS):
        return None
    v = np.asarray(vertices, dtype=np.float64)
    centre = v[[int(landmarks[name]) for name in MOUTH_LANDMARKS]].mean(axis=0)
    inner, outer = region_m
    region = np.clip((outer - np.linalg.norm(v - centre, axis=1)) / (outer - inner), 0.0, 1.0)
    return TemplateSkin(v, np.asarray(faces, dtype=np.int64), np.asarray(weights, dtype=np.float64), region)


def blend_template_weights(
    points: np.ndarray,
    weights: np.ndarray,
    template: TemplateSkin,
    reach_m: tuple[float, float] = MOUTH_REACH_M,
) -> tuple[np.ndarray, np.ndarray]:
    """C's skin weights blended towards the template's own near its mouth.

    At each point the template's weights are interpolated at the closest template surface point;
    the blend factor is that point's `TemplateSkin.region` times a reach that is 1 within
    ``reach_m[0]`` of the template's skin and falls to 0 at ``reach_m[1]`` (like the expression
    gate, `pipeline.model.ganhead.EXPRESSION_REACH_MM`): lips near the template's follow its head
    (upper lip) or jaw (lower lip); what lies farther (a beard, the mouth's inside) keeps C's.

    Args:
        points: (N, 3) float canonical points, metres, the template's frame.
        weights: (N, 5) float C's weights (rows sum to 1).
        template: the template (`mouth_template_skin`).
        reach_m: inner and outer distance from the template's skin, metres.

    Returns:
        (N, 5) float64 blended weights (rows sum to 1) and (N,) float64 the blend factor.
    """
    from pipeline.geometry.bake import interpolate, locate, surface_locator

    p = np.asarray(points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if len(p) == 0 or not (template.region > 0).any():
        return w.copy(), np.zeros(len(p))
    near = template.region > 0
    used = np.nonzero(near[template.faces].any(axis=1))[0]
    hits = locate(surface_locator(template.vertices, template.faces[used]), p)
    faces = template.faces[used]
    dist = np.linalg.norm(p - hits.points, axis=1)
    inner, outer = reach_m
    reach = np.clip((outer - dist) / (outer - inner), 0.0, 1.0)
    alpha = interpolate(template.region[:, None], faces, hits.face, hits.bary)[:, 0] * reach
    prior = interpolate(template.weights, faces, hits.face, hits.bary)
    blended = w.copy()
    sel = alpha > 0.0  # elsewhere C's weights stay bit for bit
    mixed = (1.0 - alpha[sel, None]) * w[sel] + alpha[sel, None] * prior[sel]
    blended[sel] = mixed / np.maximum(mixed.sum(axis=1, keepdims=True), 1e-12)
    return blended, alpha


@dataclass
class LodRig:
    """Rig data of one LOD, in the asset frame.

    Attributes:
        points: (V, 3) float32 bind points, metres.
        joint_indices: (V, 4) int32, sorted by weight.
        joint_weights: (V, 4) float32, descending, rows sum to 1.
        blendshapes: ``exp_00..49``, ``pose_00..35`` and (with rig maps) the 52 ARKit shapes.
        bases: the dense learned bases at the vertices (metres).
    """

    points: np.ndarray
    joint_indices: np.ndarray
    joint_weights: np.ndarray
    blendshapes: list[BlendShape]
    bases: LearnedBases


def rig_lod(
    canonical_points: np.ndarray,
    bases: LearnedBases,
    skeleton: Skeleton,
    rig_maps: RigMaps | None = None,
    *,
    threshold: float = SPARSE_THRESHOLD,
    expression_names: Sequence[str] = EXPRESSION_NAMES,
    pose_names: Sequence[str] = POSE_NAMES,
) -> LodRig:
    """Skin weights, bind points and blendshapes of one LOD from its learned bases.

    Args:
        canonical_points: (V, 3) float canonical LOD vertices, metres, asset frame.
        bases: C's bases at those vertices (`evaluate_bases`).
        skeleton: the asset's skeleton (`skeleton_from_joints`).
        rig_maps: ARKit maps; None = no ARKit shapes.
        threshold: offsets below this (metres) are left out of the sparse targets.
        expression_names: names of the 50 expression shapes.
        pose_names: names of the 36 pose-corrective shapes.

    Returns:
        `LodRig`.
    """
    ji, jw = top_influences(bases.weights)
    points = bind_points(canonical_points, bases)
    shapes = [
        sparse_shape(name, bases.expression[:, :, k], "expression", threshold)
        for k, name in enumerate(expression_names)
    ]
    shapes += [sparse_shape(name, bases.pose[:, i, :], "pose", threshold) for i, name in enumerate(pose_names)]
    if rig_maps is not None:
        offsets = arkit_offsets(points, ji, jw, bases, skeleton, rig_maps)
        shapes += [sparse_shape(n, d, "arkit", threshold) for n, d in zip(rig_maps.arkit_names, offsets, strict=True)]
    return LodRig(points.astype(np.float32), ji, jw, shapes, bases)
