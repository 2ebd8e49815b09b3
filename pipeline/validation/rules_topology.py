"""Rules third-party validators also apply: clean indexed primvars, no zero-area faces, manifold
parts, normals that match the geometry, and sparse blendshapes that hold their stated bound.

They run per Mesh prim in every ``LOD`` variant (and once per glb for the glTF side) and share
their definitions with the exporter's cleanup (`pipeline.geometry.mesh_check`), so an exported
asset passes them by construction and a hand-edited one is named precisely. Their Omniverse Asset
Validator counterparts are ``IndexedPrimvarChecker``, ``ZeroAreaFaceChecker``, ``ManifoldChecker``
and ``NormalsValidChecker``.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel

from pipeline.geometry.mesh_check import (
    NORMAL_TOLERANCE_DEG,
    ZERO_AREA,
    boundary_edges,
    degenerate_faces,
    inconsistent_winding,
    nonmanifold_edges,
    nonmanifold_vertices,
)
from pipeline.validation.context import GlbAsset, UsdAsset
from pipeline.validation.glb import GlbError
from pipeline.validation.issue import Issue
from pipeline.validation.rule_spec import AppliesTo, rule

INDEXED_PRIMVARS = "ganhead:IndexedPrimvars"
ZERO_AREA_FACES = "ganhead:ZeroAreaFaces"
MANIFOLD_PARTS = "ganhead:ManifoldParts"
NORMALS_MATCH = "ganhead:NormalsMatchGeometry"
SPARSE_BLENDSHAPES = "ganhead:SparseBlendshapes"
GLB_SPARSE_MORPHS = "ganhead:GlbSparseMorphTargets"

OPEN_REASON_ATTR = "ganhead:openReason"  # on a part mesh that is open on purpose: why
MIN_OFFSET_ATTR = "ganhead:blendshapeMinOffset"
_BOUND_SLACK = 1e-6  # relative: float32 offsets compared with a float32 bound
_SKIP_TYPES = {
    Sdf.ValueTypeNames.BoolArray,
    Sdf.ValueTypeNames.UCharArray,
    Sdf.ValueTypeNames.IntArray,
    Sdf.ValueTypeNames.UIntArray,
    Sdf.ValueTypeNames.Int64Array,
    Sdf.ValueTypeNames.UInt64Array,
}
_LISTED = 3  # vertices or edges named in a message
_SIGNED_NORMALIZED = {5120: 127.0, 5122: 32767.0}  # BYTE, SHORT


def _mesh_arrays(prim: Usd.Prim) -> tuple[np.ndarray, np.ndarray] | None:
    """(V, 3) float64 points and (F, 3) int64 triangles, or None when the mesh is not a valid triangle mesh.

    Meshes that are not triangles, or whose indices are out of range, are ``ganhead:MeshTopology``'s.
    """
    mesh = UsdGeom.Mesh(prim)
    points, counts = mesh.GetPointsAttr().Get(), mesh.GetFaceVertexCountsAttr().Get()
    indices = mesh.GetFaceVertexIndicesAttr().Get()
    if not points or not counts or indices is None:
        return None
    counts, indices = np.asarray(counts), np.asarray(indices, np.int64)
    if np.any(counts != 3) or len(indices) != 3 * len(counts) or indices.min() < 0 or indices.max() >= len(points):
        return None
    return np.asarray(points, np.float64), indices.reshape(-1, 3)


def _listed(items: np.ndarray) -> str:
    shown = ", ".join(str(x.tolist() if hasattr(x, "tolist") else x) for x in items[:_LISTED])
    return shown + (f" and {len(items) - _LISTED} more" if len(items) > _LISTED else "")


@rule(
    name=INDEXED_PRIMVARS,
    doc="Every non-constant float primvar of a mesh (st and the like) stores each distinct value once, "
    "indexed, and every stored value is used, so no validator finds values that could be indexed.",
    keywords={"usd", "geometry", "omniverse", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_indexed_primvars(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    issues: list[Issue] = []
    for primvar in UsdGeom.PrimvarsAPI(prim).GetPrimvarsWithAuthoredValues():
        if primvar.GetInterpolation() == UsdGeom.Tokens.constant or primvar.GetTypeName() in _SKIP_TYPES:
            continue
        if primvar.GetNamespace() == "primvars:skel" or primvar.GetElementSize() > 1:
            continue  # UsdSkel's influences are per point by definition
        values = primvar.Get()
        if values is None or not primvar.GetTypeName().isArray:
            continue
        arr = np.asarray(values)
        if arr.ndim == 1:
            arr = arr[:, None]
        n_unique = len(np.unique(arr, axis=0))
        name = primvar.GetPrimvarName()
        if n_unique < len(arr):
            what = "indexed" if primvar.IsIndexed() else "not indexed"
            issues.append(
                asset.issue(
                    INDEXED_PRIMVARS,
                    "RepeatedValues",
                    prim,
                    f"primvars:{name} ({what}) stores {len(arr) - n_unique} repeated values of {len(arr)}; "
                    "store each value once and index it",
                )
            )
        if primvar.IsIndexed():
            indices = np.asarray(primvar.GetIndices(), np.int64)
            in_range = indices[(indices >= 0) & (indices < len(arr))]
            unused = len(arr) - len(np.unique(in_range))
            if unused:
                issues.append(
                    asset.issue(
                        INDEXED_PRIMVARS,
                        "UnusedValues",
                        prim,
                        f"primvars:{name} stores {unused} values its indices never use",
                    )
                )
    return issues


@rule(
    name=ZERO_AREA_FACES,
    doc=f"No face of a mesh repeats a point or has an area of {ZERO_AREA:g} m² or less (degenerate faces break "
    "normals and tangents and are flagged by third-party validators).",
    keywords={"usd", "geometry", "omniverse", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_zero_area_faces(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    arrays = _mesh_arrays(prim)
    if arrays is None:
        return []
    points, faces = arrays
    bad = np.nonzero(degenerate_faces(points.astype(np.float32), faces))[0]
    if len(bad) == 0:
        return []
    return [
        asset.issue(
            ZERO_AREA_FACES,
            "ZeroAreaFaces",
            prim,
            f"{len(bad)} of {len(faces)} faces have zero area or repeat a point (faces {_listed(bad)})",
        )
    ]


@rule(
    name=MANIFOLD_PARTS,
    doc="Every part mesh is manifold: no edge has more than two faces, every point's faces form one fan, "
    "neighbouring faces wind the same way; a mesh with boundary edges (open) states why in ganhead:openReason.",
    keywords={"usd", "geometry", "parts", "omniverse", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_manifold_parts(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    arrays = _mesh_arrays(prim)
    if arrays is None:
        return []
    _, faces = arrays
    issues: list[Issue] = []
    edges = nonmanifold_edges(faces)
    if len(edges):
        issues.append(
            asset.issue(
                MANIFOLD_PARTS,
                "NonManifoldEdges",
                prim,
                f"{len(edges)} edges have more than two faces (point pairs {_listed(edges)})",
            )
        )
    vertices = nonmanifold_vertices(faces)
    if len(vertices):
        issues.append(
            asset.issue(
                MANIFOLD_PARTS,
                "NonManifoldVertices",
                prim,
                f"{len(vertices)} points join faces that share no edge (bowties; points {_listed(vertices)})",
            )
        )
    flipped = inconsistent_winding(faces)
    if flipped:
        issues.append(
            asset.issue(
                MANIFOLD_PARTS,
                "InconsistentWinding",
                prim,
                f"{flipped} edges are traversed the same way by both their faces",
            )
        )
    open_edges = boundary_edges(faces)
    reason = prim.GetAttribute(OPEN_REASON_ATTR)
    if len(open_edges) and not (reason and reason.HasAuthoredValue() and str(reason.Get()).strip()):
        issues.append(
            asset.issue(
                MANIFOLD_PARTS,
                "OpenWithoutReason",
                prim,
                f"{len(open_edges)} boundary edges (the mesh is open) but no {OPEN_REASON_ATTR} says why",
            )
        )
    return issues


def _corner_normals(mesh: UsdGeom.Mesh, n_points: int, n_corners: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Per face corner: the authored normal and a smoothing-group key, or None without usable normals.

    Vertex (and varying) normals make one group per point; faceVarying normals make one group per
    point and distinct normal, so a point with two normals is an intended hard edge between them.
    """
    primvar = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals")
    if primvar and primvar.HasAuthoredValue():
        values, interpolation = primvar.ComputeFlattened(), primvar.GetInterpolation()
    else:
        values, interpolation = mesh.GetNormalsAttr().Get(), mesh.GetNormalsInterpolation()
    if values is None or len(values) == 0:
        return None
    normals = np.asarray(values, np.float64)
    if interpolation in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(normals) == n_points:
        return normals, np.arange(n_points)
    if interpolation == UsdGeom.Tokens.faceVarying and len(normals) == n_corners:
        return normals, np.zeros(n_corners, np.int64) - 1  # grouped by the caller
    return None  # sizes are ganhead:MeshTopology's; uniform/constant normals describe faces, not smoothing


@rule(
    name=NORMALS_MATCH,
    doc=f"Authored normals lie within {NORMAL_TOLERANCE_DEG:g} degrees of the area-weighted normals of the faces "
    "around each point (per smoothing group, so intended hard edges written as faceVarying normals are kept); "
    "normals that disagree with the geometry shade as dark or bright patches.",
    keywords={"usd", "geometry", "shading", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("Mesh",),
)
def check_normals_match_geometry(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    arrays = _mesh_arrays(prim)
    if arrays is None:
        return []
    points, faces = arrays
    corners = _corner_normals(UsdGeom.Mesh(prim), len(points), faces.size)
    if corners is None:
        return []
    normals, group = corners
    vertex = faces.reshape(-1)
    if len(normals) == faces.size:  # faceVarying: a group is a point together with one normal value
        keys = np.concatenate([vertex[:, None].astype(np.float64), np.round(normals, 5)], axis=1)
        _, group = np.unique(keys, axis=0, return_inverse=True)
        group = group.reshape(-1)
        corner_normal = normals
    else:
        corner_normal = normals[vertex]
        group = vertex
    tri = points[faces]
    face_normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    summed = np.zeros((int(group.max()) + 1, 3))
    np.add.at(summed, group, np.repeat(face_normal, 3, axis=0))
    geometric = summed[group]
    lg, ln = np.linalg.norm(geometric, axis=1), np.linalg.norm(corner_normal, axis=1)
    ok = (lg > 0) & (ln > 0)
    cos = np.ones(len(group))
    cos[ok] = np.einsum("ij,ij->i", geometric[ok], corner_normal[ok]) / (lg[ok] * ln[ok])
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    bad_points = np.unique(vertex[angle > NORMAL_TOLERANCE_DEG])
    if len(bad_points) == 0:
        return []
    worst = int(vertex[int(np.argmax(angle))])
    return [
        asset.issue(
            NORMALS_MATCH,
            "NormalsDisagree",
            prim,
            f"{len(bad_points)} of {len(points)} points have normals more than {NORMAL_TOLERANCE_DEG:g} degrees "
            f"from their faces' (worst {angle.max():.1f} degrees at point {worst}, "
            f"{np.round(points[worst], 4).tolist()} m)",
        )
    ]


@rule(
    name=SPARSE_BLENDSHAPES,
    doc="An asset with blendshapes states its sparse bound (ganhead:blendshapeMinOffset, metres) on the SkelRoot, "
    "and every BlendShape lists its points (pointIndices) and stores no offset shorter than the bound (except a "
    "one-point shape, which keeps a shape that moves less than the bound present by name).",
    keywords={"usd", "skel", "size", "ci"},
    applies_to=AppliesTo.USD_PRIM,
    prim_types=("SkelRoot",),
)
def check_sparse_blendshapes(asset: UsdAsset, prim: Usd.Prim) -> list[Issue]:
    shapes = [p for p in Usd.PrimRange(prim) if p.IsA(UsdSkel.BlendShape)]
    if not shapes:
        return []
    attr = prim.GetAttribute(MIN_OFFSET_ATTR)
    if not attr or not attr.HasAuthoredValue():
        return [
            asset.issue(
                SPARSE_BLENDSHAPES,
                "MissingBound",
                prim,
                f"{len(shapes)} blendshapes but no {MIN_OFFSET_ATTR} states which offsets were left out",
            )
        ]
    bound = float(attr.Get())
    issues: list[Issue] = []
    for shape_prim in shapes:
        shape = UsdSkel.BlendShape(shape_prim)
        offsets = shape.GetOffsetsAttr().Get()
        if not shape.GetPointIndicesAttr().HasAuthoredValue():
            issues.append(
                asset.issue(SPARSE_BLENDSHAPES, "DenseShape", shape_prim, "no pointIndices: every point is stored")
            )
            continue
        if offsets is None or len(offsets) == 0:
            continue
        length = np.linalg.norm(np.asarray(offsets, np.float64), axis=1)
        small = int(np.sum(length < bound * (1.0 - _BOUND_SLACK)))
        if small and len(length) > 1:
            issues.append(
                asset.issue(
                    SPARSE_BLENDSHAPES,
                    "BoundNotHeld",
                    shape_prim,
                    f"{small} of {len(length)} offsets are shorter than the stated bound {bound * 1e3:g} mm "
                    f"(shortest {length.min() * 1e3:.4g} mm)",
                )
            )
    return issues


def _one_point(values: np.ndarray) -> bool:
    """Whether all (N, 3) displacements are one and the same (one point, copied at UV seams)."""
    return len(values) == 0 or bool(np.all(values == values[0]))


@rule(
    name=GLB_SPARSE_MORPHS,
    doc="A glb with morph targets states its sparse bound (asset.extras.ganhead.blendshapeMinOffset, metres), and "
    "no morph target stores a non-zero displacement shorter than it (except a target of one point, which may "
    "appear on several vertices where UV seams split it).",
    keywords={"gltf", "size", "ci"},
    applies_to=AppliesTo.GLB_FILE,
)
def check_glb_sparse_morph_targets(glb: GlbAsset) -> list[Issue]:
    if glb.glb is None:
        return []
    targets = [
        (m, p, t, target["POSITION"])
        for m, mesh in enumerate(glb.glb.list("meshes"))
        for p, prim in enumerate(mesh.get("primitives", []))
        for t, target in enumerate(prim.get("targets", []))
        if isinstance(target, dict) and isinstance(target.get("POSITION"), int)
    ]
    if not targets:
        return []
    extras = glb.glb.json.get("asset", {}).get("extras", {}).get("ganhead", {})
    bound = extras.get("blendshapeMinOffset") if isinstance(extras, dict) else None
    if not isinstance(bound, int | float) or isinstance(bound, bool) or bound < 0:
        return [
            glb.issue(
                GLB_SPARSE_MORPHS,
                "MissingBound",
                "/asset/extras/ganhead",
                f"{len(targets)} morph targets but no blendshapeMinOffset states which offsets were left out",
            )
        ]
    issues: list[Issue] = []
    accessors = glb.glb.list("accessors")
    for m, p, t, accessor in targets:
        try:
            values = np.asarray(glb.glb.read_accessor(accessor), np.float64).reshape(-1, 3)
        except (GlbError, ValueError, IndexError):
            continue  # unreadable accessors are ganhead:GlbAccessors'
        step = 0.0
        info = accessors[accessor] if 0 <= accessor < len(accessors) else {}
        if info.get("normalized") and info.get("componentType") in _SIGNED_NORMALIZED:
            step = 1.0 / _SIGNED_NORMALIZED[info["componentType"]]  # KHR_mesh_quantization
            values = values * step
        length = np.linalg.norm(values, axis=1)
        # a quantised value may round below the bound by up to half a step per component
        floor = float(bound) * (1.0 - _BOUND_SLACK) - 0.5 * step * np.sqrt(3.0)
        small = int(np.sum((length > 0) & (length < floor)))
        if small and not _one_point(values[length > 0]):
            issues.append(
                glb.issue(
                    GLB_SPARSE_MORPHS,
                    "BoundNotHeld",
                    f"/meshes/{m}/primitives/{p}/targets/{t}",
                    f"{small} displacements are shorter than the stated bound {float(bound) * 1e3:g} mm",
                )
            )
    return issues
