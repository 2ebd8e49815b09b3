"""The USD asset's up axis: Y (the asset frame, glTF's) or Z (Omniverse, Isaac Sim).

For Z up the whole asset is rotated +90° about X, ``(x, y, z) → (x, −z, y)``: points, normals,
blendshape offsets and the skeleton's bind transforms turn with it, and so does the root joint's
rest transform (the children's rest transforms are relative to their parents and stay). A FLAME
pose θ keeps its meaning, since every joint rotates about its own rest frame
(``rest_j @ R(θ_j)``), so animation written for either axis poses the same head. The face then
looks towards −Y and the top of the head points to +Z.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.asset import AvatarAsset, BlendShape, LodMesh, Skeleton
from pipeline.errors import UserError

UP_AXES = ("Y", "Z")
Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _rotate(v: np.ndarray) -> np.ndarray:
    return (np.asarray(v, np.float64) @ Y_TO_Z.T).astype(np.float32)


def _lod(lod: LodMesh) -> LodMesh:
    return dataclasses.replace(
        lod,
        points=_rotate(lod.points),
        normals=None if lod.normals is None else _rotate(lod.normals),
        blendshapes=[BlendShape(s.name, _rotate(s.offsets), s.point_indices, s.group) for s in lod.blendshapes],
    )


def _skeleton(skel: Skeleton) -> Skeleton:
    m = np.eye(4)
    m[:3, :3] = Y_TO_Z
    bind = np.einsum("ij,njk->nik", m, np.asarray(skel.bind_transforms, np.float64))
    rest = np.asarray(skel.rest_transforms, np.float64).copy()
    roots = np.asarray(skel.parents) < 0
    rest[roots] = np.einsum("ij,njk->nik", m, rest[roots])
    return dataclasses.replace(skel, bind_transforms=bind, rest_transforms=rest)


def orient(asset: AvatarAsset, up_axis: str) -> AvatarAsset:
    """``asset`` as the USD file with ``up_axis`` holds it (Y: unchanged; Z: rotated, see the module)."""
    if up_axis not in UP_AXES:
        raise UserError(f"export.usd.up_axis: expected one of {', '.join(UP_AXES)}, got {up_axis!r}")
    if up_axis == "Y":
        return asset
    return dataclasses.replace(asset, lods=[_lod(lod) for lod in asset.lods], skeleton=_skeleton(asset.skeleton))
