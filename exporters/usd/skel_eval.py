"""Evaluate a stage's skinned meshes the way UsdSkel does (BlendShapeQuery + SkinningQuery).

Used by tests and checks to compare UsdSkel's deformation with `pipeline.geometry.skinning`.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdSkel


def usdskel_points(stage: Usd.Stage, time: float | Usd.TimeCode = Usd.TimeCode.Default()) -> dict[str, np.ndarray]:
    """Deformed points of every skinned mesh under every SkelRoot at ``time``.

    Blendshapes come first (weights from the bound SkelAnimation, remapped to the mesh's
    ``skel:blendShapes``), then linear blend skinning with the animated skeleton.

    Args:
        stage: an opened stage.
        time: time code (a float is a frame time code).

    Returns:
        mesh prim path → (V, 3) float64 points in the SkelRoot's space (metres for our assets).
    """
    t = time if isinstance(time, Usd.TimeCode) else Usd.TimeCode(float(time))
    cache = UsdSkel.Cache()
    out: dict[str, np.ndarray] = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdSkel.Root):
            continue
        root = UsdSkel.Root(prim)
        cache.Populate(root, Usd.TraverseInstanceProxies())
        for binding in cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies()):
            skel_query = cache.GetSkelQuery(binding.GetSkeleton())
            xforms = skel_query.ComputeSkinningTransforms(t)
            anim_query = skel_query.GetAnimQuery()
            for skin_query in binding.GetSkinningTargets():
                mesh_prim = skin_query.GetPrim()
                points = UsdGeom.Mesh(mesh_prim).GetPointsAttr().Get(t)
                if skin_query.HasBlendShapes() and anim_query:
                    weights = anim_query.ComputeBlendShapeWeights(t)
                    mapper = skin_query.GetBlendShapeMapper()
                    if weights is not None and len(weights) and mapper is not None:
                        shape_weights = mapper.Remap(weights)
                        bs_query = UsdSkel.BlendShapeQuery(UsdSkel.BindingAPI(mesh_prim))
                        sub_weights, bs_indices, sub_indices = bs_query.ComputeSubShapeWeights(shape_weights)
                        ok = bs_query.ComputeDeformedPoints(
                            sub_weights,
                            bs_indices,
                            sub_indices,
                            bs_query.ComputeBlendShapePointIndices(),
                            bs_query.ComputeSubShapePointOffsets(),
                            points,
                        )
                        if not ok:
                            raise RuntimeError(f"{mesh_prim.GetPath()}: UsdSkel blendshape evaluation failed")
                if not skin_query.ComputeSkinnedPoints(xforms, points, t):
                    raise RuntimeError(f"{mesh_prim.GetPath()}: UsdSkel skinning failed")
                out[str(mesh_prim.GetPath())] = np.asarray(points, dtype=np.float64)
    return out
