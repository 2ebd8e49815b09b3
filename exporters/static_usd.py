"""A static (unrigged) mesh as a USD layer: for quick looks at a posed head."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from pipeline.atomic import atomic_path


def write_static_usd(
    path: Path,
    points: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray | None = None,
    prim_name: str = "Mesh",
) -> Path:
    """Write one Mesh prim (metres, Y up) with optional vertex displayColor, atomically.

    Args:
        path: .usda/.usdc/.usd file to write.
        points: (V, 3) float metres, Y up, face towards +Z.
        faces: (F, 3) int triangles.
        colors: (V, 3) float in [0, 1], or None.
        prim_name: name of the default prim (a valid USD identifier).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=path.suffix) as tmp:  # USD picks the file format from the suffix
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.meters)
        root = UsdGeom.Xform.Define(stage, Sdf.Path(f"/{prim_name}"))
        stage.SetDefaultPrim(root.GetPrim())
        mesh = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild("Geom"))
        pts = np.ascontiguousarray(points, dtype=np.float32)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, np.int32).ravel()))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateExtentAttr([Gf.Vec3f(*pts.min(axis=0).tolist()), Gf.Vec3f(*pts.max(axis=0).tolist())])
        if colors is not None:
            primvar = mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
            primvar.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(colors, np.float32)))
        stage.GetRootLayer().Save()
        del stage
    return path
