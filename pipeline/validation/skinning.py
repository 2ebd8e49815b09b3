"""UsdSkel helpers shared by the skinning rules: find skinned meshes, read their influences,
and deform them at the animation's samples or at probe poses.

Frames: everything stays in USD's own conventions. Points are in the mesh's local space; Gf
matrices are row-vector (``p' = p · M``); skinned points come out in skeleton space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

SPLIT_SUFFIXES = ("_pos", "_neg")


@dataclass
class SkinTarget:
    """One mesh that UsdSkel skins.

    Attributes:
        prim: the mesh prim.
        skel_query: the bound skeleton's query.
        skinning_query: UsdSkel's skinning query for the mesh.
    """

    prim: Usd.Prim
    skel_query: UsdSkel.SkeletonQuery
    skinning_query: UsdSkel.SkinningQuery


def skel_roots(stage: Usd.Stage) -> list[Usd.Prim]:
    """Every SkelRoot prim on the stage (instance proxies included)."""
    return [p for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdSkel.Root)]


def skin_targets(stage: Usd.Stage) -> tuple[list[SkinTarget], list[Usd.Prim]]:
    """UsdSkel's view of the stage.

    Returns:
        ``(targets, unreached)``: the meshes UsdSkel skins, and meshes below a SkelRoot that carry
        joint influences and an inherited skeleton yet UsdSkel does not reach (an ancestor that is
        not Imageable prunes its traversal, for example).
    """
    pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    targets: list[SkinTarget] = []
    unreached: list[Usd.Prim] = []
    for root_prim in skel_roots(stage):
        root = UsdSkel.Root(root_prim)
        cache = UsdSkel.Cache()
        cache.Populate(root, pred)
        reached: set[str] = set()
        for binding in cache.ComputeSkelBindings(root, pred):
            skel_query = cache.GetSkelQuery(binding.GetSkeleton())
            for query in binding.GetSkinningTargets():
                prim = query.GetPrim()
                reached.add(str(prim.GetPath()))
                if prim.IsA(UsdGeom.Mesh):
                    targets.append(SkinTarget(prim, skel_query, query))
        for prim in Usd.PrimRange(root_prim, pred):
            binding_api = UsdSkel.BindingAPI(prim)
            if (
                prim.IsA(UsdGeom.Mesh)
                and str(prim.GetPath()) not in reached
                and binding_api.GetJointIndicesPrimvar().HasAuthoredValue()
                and binding_api.GetInheritedSkeleton()
            ):
                unreached.append(prim)
    return targets, unreached


def influence_arrays(prim: Usd.Prim) -> tuple[np.ndarray, np.ndarray] | None:
    """(V, k) int joint indices and (V, k) float weights when they are structurally sound.

    Sound means: both primvars authored, same element size and interpolation (``vertex`` or
    ``constant``), and sizes that match the point count. Returns None otherwise (the
    ``ganhead:JointInfluencesConsistent`` rule says why).
    """
    api = UsdSkel.BindingAPI(prim)
    ji_pv, jw_pv = api.GetJointIndicesPrimvar(), api.GetJointWeightsPrimvar()
    if not (ji_pv.HasAuthoredValue() and jw_pv.HasAuthoredValue()):
        return None
    k = ji_pv.GetElementSize()
    interp = ji_pv.GetInterpolation()
    if k < 1 or jw_pv.GetElementSize() != k or jw_pv.GetInterpolation() != interp:
        return None
    if interp not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.constant):
        return None
    ji = np.asarray(ji_pv.Get(), dtype=np.int64)
    jw = np.asarray(jw_pv.Get(), dtype=np.float64)
    points = UsdGeom.Mesh(prim).GetPointsAttr().Get() if prim.IsA(UsdGeom.Mesh) else None
    rows = (len(points) if points is not None else 0) if interp == UsdGeom.Tokens.vertex else 1
    if ji.size != rows * k or jw.size != rows * k:
        return None
    return ji.reshape(rows, k), jw.reshape(rows, k)


def joint_count(prim: Usd.Prim) -> int | None:
    """How many joints a mesh's indices may address: its own ``skel:joints`` or its skeleton's."""
    api = UsdSkel.BindingAPI(prim)
    own = api.GetJointsAttr().Get()
    if own is not None and len(own) > 0:
        return len(own)
    skel = api.GetInheritedSkeleton()
    if not skel:
        return None
    joints = skel.GetJointsAttr().Get()
    return len(joints) if joints is not None else 0


def blendshape_targets(prim: Usd.Prim) -> tuple[list[str], list[Usd.Prim | None]]:
    """The mesh's ``skel:blendShapes`` tokens and the prims its ``skel:blendShapeTargets`` name
    (None where a target is not a BlendShape prim)."""
    api = UsdSkel.BindingAPI(prim)
    names = [str(t) for t in (api.GetBlendShapesAttr().Get() or [])]
    stage = prim.GetStage()
    prims: list[Usd.Prim | None] = []
    for path in api.GetBlendShapeTargetsRel().GetForwardedTargets():
        target = stage.GetPrimAtPath(path)
        prims.append(target if target and target.IsA(UsdSkel.BlendShape) else None)
    return names, prims


def blendshapes_sound(prim: Usd.Prim, n_points: int) -> bool:
    """True when tokens match targets one to one and every target's offsets fit the mesh."""
    names, targets = blendshape_targets(prim)
    if len(names) != len(targets) or any(t is None for t in targets):
        return False
    for target in targets:
        shape = UsdSkel.BlendShape(target)
        offsets = shape.GetOffsetsAttr().Get()
        indices = shape.GetPointIndicesAttr().Get()
        n_off = len(offsets) if offsets is not None else 0
        off = np.asarray(offsets, dtype=np.float64) if n_off else np.zeros((0, 3))
        if not np.all(np.isfinite(off)):
            return False
        if indices is None or len(indices) == 0:
            if n_off != n_points:
                return False
        else:
            idx = np.asarray(indices)
            if len(idx) != n_off or idx.min() < 0 or idx.max() >= n_points:
                return False
    return True


def structure_sound(prim: Usd.Prim) -> bool:
    """True when a skinned mesh's data is structurally usable by UsdSkel: points, sound influence
    arrays (`influence_arrays`) with every joint index in range, and sound blendshapes
    (`blendshapes_sound`). The rules that own those facts report what is wrong otherwise."""
    points = UsdGeom.Mesh(prim).GetPointsAttr().Get()
    arrays = influence_arrays(prim)
    n_joints = joint_count(prim)
    if points is None or len(points) == 0 or arrays is None or n_joints is None:
        return False
    ji = arrays[0]
    if (ji < 0).any() or (ji >= n_joints).any():
        return False
    return blendshapes_sound(prim, len(points))


def split_base(name: str) -> tuple[str, bool]:
    """``("exp_03", True)`` for ``exp_03_pos``/``exp_03_neg``; ``(name, False)`` otherwise."""
    for suffix in SPLIT_SUFFIXES:
        if name.endswith(suffix):
            return name[: -len(suffix)], True
    return name, False


def shape_weights(names: list[str], scales: list[float], coefficients: dict[str, float]) -> np.ndarray:
    """Per-shape weights that realise signed source ``coefficients`` (e.g. ψ, pose features).

    Args:
        names: the mesh's shape names (``exp_00_pos``, ``exp_00``, ``jawOpen``, ...).
        scales: the signed source coefficient that weight 1 of each shape stands for.
        coefficients: source name (``exp_00``, ``pose_12``) → signed value; others are 0.

    Returns:
        (len(names),) float32 weights: ``c / scale`` for unsplit shapes, ``max(c / scale, 0)`` for
        the ``_pos``/``_neg`` halves.
    """
    out = np.zeros(len(names), np.float32)
    for i, (name, scale) in enumerate(zip(names, scales, strict=True)):
        base, split = split_base(name)
        c = coefficients.get(base, 0.0)
        if c == 0.0 or scale == 0.0 or not math.isfinite(scale):
            continue
        w = c / scale
        out[i] = max(w, 0.0) if split else w
    return out


def deform(
    target: SkinTarget,
    points: np.ndarray,
    skinning: np.ndarray,
    shape_w: np.ndarray | None,
    time: Usd.TimeCode,
) -> np.ndarray | None:
    """Blendshapes then linear blend skinning, both by UsdSkel.

    Args:
        target: the mesh and its queries.
        points: (V, 3) float mesh-local rest points.
        skinning: (J, 4, 4) float64 skinning transforms in the skeleton's joint order (row-vector).
        shape_w: (S,) float weights in the mesh's ``skel:blendShapes`` order, or None for none.
        time: the time code UsdSkel reads varying data at.

    Returns:
        (V, 3) float64 skinned points in skeleton space, or None when UsdSkel refused.
    """
    pts = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points, dtype=np.float32))
    if shape_w is not None and len(shape_w) and np.any(shape_w != 0):
        query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(target.prim))
        sub_w, bs_idx, sub_idx = query.ComputeSubShapeWeights(Vt.FloatArray.FromNumpy(shape_w.astype(np.float32)))
        ok = query.ComputeDeformedPoints(
            sub_w, bs_idx, sub_idx, query.ComputeBlendShapePointIndices(), query.ComputeSubShapePointOffsets(), pts
        )
        if not ok:
            return None
    xforms = Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(skinning, dtype=np.float64))
    if not target.skinning_query.ComputeSkinnedPoints(xforms, pts, time):
        return None
    return np.asarray(pts, dtype=np.float64)


def rotation(axis: str, angle: float) -> np.ndarray:
    """(4, 4) float64 row-vector Gf-convention rotation by ``angle`` radians about ``axis``."""
    vec = {"x": Gf.Vec3d(1, 0, 0), "y": Gf.Vec3d(0, 1, 0), "z": Gf.Vec3d(0, 0, 1)}[axis]
    return np.asarray(Gf.Matrix4d().SetRotate(Gf.Rotation(vec, math.degrees(angle))), dtype=np.float64)


def skinning_transforms(skel_query: UsdSkel.SkeletonQuery, local_rotations: dict[int, np.ndarray]) -> np.ndarray | None:
    """Skinning transforms (J, 4, 4) for the rest pose with extra joint-local rotations.

    Args:
        skel_query: the skeleton.
        local_rotations: joint index → (4, 4) row-vector rotation applied in the joint's own frame.

    Returns:
        ``inverse(bind) · world`` per joint (row-vector convention), or None without rest/bind poses.
    """
    if not (skel_query.HasRestPose() and skel_query.HasBindPose()):
        return None
    local = np.asarray(skel_query.ComputeJointLocalTransforms(Usd.TimeCode.Default(), True), dtype=np.float64)
    bind = np.asarray(skel_query.GetJointWorldBindTransforms(), dtype=np.float64)
    parents = list(skel_query.GetTopology().GetParentIndices())
    if local.shape[0] != len(parents) or bind.shape[0] != len(parents):
        return None
    world = np.zeros_like(local)
    for j, parent in enumerate(parents):
        m = local[j]
        if j in local_rotations:
            m = local_rotations[j] @ m
        world[j] = m if parent < 0 else m @ world[parent]
    return np.linalg.inv(bind) @ world


def pose_features(rotations: dict[str, np.ndarray]) -> dict[str, float]:
    """FLAME pose-corrective coefficients ``pose_00..pose_35`` for joint-local rotations.

    Args:
        rotations: joint name (``neck``, ``jaw``, ``left_eye``, ``right_eye``) → (4, 4) row-vector
            rotation; absent joints are at rest.

    Returns:
        ``pose_XX`` → entry XX of ``(R_j − I)`` row-major over joints 1..4, with ``R_j`` in the
        column-vector convention (the transpose of the Gf matrix).
    """
    out: dict[str, float] = {}
    for j, name in enumerate(("neck", "jaw", "left_eye", "right_eye")):
        r = rotations.get(name)
        block = np.zeros((3, 3)) if r is None else r[:3, :3].T - np.eye(3)
        for k, value in enumerate(block.ravel()):
            out[f"pose_{9 * j + k:02d}"] = float(value)
    return out
