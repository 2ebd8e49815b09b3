"""UsdSkel pieces: the Skeleton prim and the skinned Mesh with its sparse BlendShapes.

Asset matrices are column-vector (``p' = M @ p``); Gf is row-vector, so every matrix is
transposed on the way in.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from exporters.usd.blendshape_split import ExportShape
from pipeline.asset import LodMesh, Skeleton

BLENDSHAPE_SCALES_ATTR = "ganhead:blendshapeScales"


def to_gf_matrices(mats: np.ndarray) -> Vt.Matrix4dArray:
    """(N, 4, 4) column-vector matrices → Vt.Matrix4dArray in Gf's row-vector convention."""
    arr = np.ascontiguousarray(np.transpose(np.asarray(mats, dtype=np.float64), (0, 2, 1)))
    return Vt.Matrix4dArray.FromNumpy(arr)


def define_skeleton(stage: Usd.Stage, path: Sdf.Path, skeleton: Skeleton) -> UsdSkel.Skeleton:
    """Define the Skeleton prim with joints, jointNames, bind (world) and rest (local) transforms.

    Args:
        stage: the stage being authored.
        path: prim path, e.g. ``/<AssetId>/Skel``.
        skeleton: joints in parent-before-child order.

    Returns:
        the Skeleton schema (with SkelBindingAPI applied, for ``skel:animationSource`` later).
    """
    skel = UsdSkel.Skeleton.Define(stage, path)
    skel.CreateJointsAttr(Vt.TokenArray(skeleton.joint_paths))
    skel.CreateJointNamesAttr(Vt.TokenArray(list(skeleton.joint_names)))
    skel.CreateBindTransformsAttr(to_gf_matrices(skeleton.bind_transforms))
    skel.CreateRestTransformsAttr(to_gf_matrices(skeleton.rest_transforms))
    return skel


def define_mesh(stage: Usd.Stage, path: Sdf.Path, lod: LodMesh) -> UsdGeom.Mesh:
    """Define the triangle mesh: points, faces, vertex normals, indexed faceVarying ``st``.

    Args:
        stage: the stage (edit target may be a variant).
        path: prim path, e.g. ``/<AssetId>/Geom/Head``.
        lod: the LOD (points in metres, asset frame, bind pose).

    Returns:
        the Mesh schema.
    """
    mesh = UsdGeom.Mesh.Define(stage, path)
    points = np.ascontiguousarray(lod.points, dtype=np.float32)
    faces = np.ascontiguousarray(lod.faces, dtype=np.int32)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDoubleSidedAttr(False)
    lo, hi = points.min(axis=0), points.max(axis=0)
    mesh.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    if lod.normals is not None:
        mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(lod.normals, dtype=np.float32)))
        mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(lod.uvs, dtype=np.float32)))
    st.SetIndices(Vt.IntArray.FromNumpy(np.ascontiguousarray(lod.uv_faces, dtype=np.int32).reshape(-1)))
    return mesh


def bind_skin(mesh: UsdGeom.Mesh, skeleton_path: Sdf.Path, lod: LodMesh) -> UsdSkel.BindingAPI:
    """Apply SkelBindingAPI: skeleton rel, 4-influence vertex joint indices/weights, geomBind.

    Influences are sorted by weight and renormalised through UsdSkel's own helpers.

    Args:
        mesh: the mesh defined by `define_mesh`.
        skeleton_path: path of the Skeleton prim.
        lod: supplies (V, K) ``joint_indices``/``joint_weights``.

    Returns:
        the binding API of the mesh.
    """
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton_path])
    n_influences = int(lod.joint_indices.shape[1])
    indices = Vt.IntArray.FromNumpy(np.ascontiguousarray(lod.joint_indices, dtype=np.int32).reshape(-1))
    weights = Vt.FloatArray.FromNumpy(np.ascontiguousarray(lod.joint_weights, dtype=np.float32).reshape(-1))
    UsdSkel.SortInfluences(indices, weights, n_influences)
    UsdSkel.NormalizeWeights(weights, n_influences)
    binding.CreateJointIndicesPrimvar(False, n_influences).Set(indices)
    binding.CreateJointWeightsPrimvar(False, n_influences).Set(weights)
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    return binding


def define_blendshapes(binding: UsdSkel.BindingAPI, shapes: Sequence[ExportShape]) -> None:
    """Child BlendShape prims, ``skel:blendShapes`` + targets (same order) and the scales.

    Args:
        binding: SkelBindingAPI of the mesh.
        shapes: the shapes to write (from `exporters.usd.blendshape_split.export_shapes`).
    """
    prim = binding.GetPrim()
    stage = prim.GetStage()
    targets = []
    for shape in shapes:
        bs = UsdSkel.BlendShape.Define(stage, prim.GetPath().AppendChild(shape.name))
        bs.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(shape.offsets, dtype=np.float32)))
        bs.CreatePointIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(shape.point_indices, np.int32)))
        targets.append(bs.GetPath())
    binding.CreateBlendShapesAttr(Vt.TokenArray([s.name for s in shapes]))
    binding.CreateBlendShapeTargetsRel().SetTargets(targets)
    prim.CreateAttribute(BLENDSHAPE_SCALES_ATTR, Sdf.ValueTypeNames.FloatArray, custom=True).Set(
        Vt.FloatArray([float(s.scale) for s in shapes])
    )
