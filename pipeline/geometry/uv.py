"""UV atlases with xatlas: one atlas per LOD, charts padded, sized for the LOD's texture.

The layout is indexed faceVarying, as `pipeline.asset.LodMesh` stores it: ``uvs`` (T, 2) and
``uv_faces`` (F, 3), with the mesh's own vertices and face order kept (xatlas keeps the face order;
this is checked). UVs are in [0, 1], origin bottom-left (USD/OpenGL); image row 0 is ``v = 1``.

Pure numpy + xatlas; no I/O. Points may be in any frame (only relative sizes matter).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xatlas
from scipy import sparse
from scipy.sparse import csgraph

from pipeline.geometry.extract import face_areas

DEFAULT_PADDING = 4
DEFAULT_MAX_CHART_FRACTION = 0.02  # on big meshes charts grow up to this share of the surface (much faster)
CHART_LIMIT_FACES = 20_000  # meshes with more faces get the chart-area limit


@dataclass
class UvLayout:
    """An atlas for one mesh.

    Attributes:
        uvs: (T, 2) float32 in [0, 1], origin bottom-left.
        uv_faces: (F, 3) int32 indices into ``uvs`` per face corner, same face order as the mesh.
        size: texture width = height it was packed for, pixels.
        padding: the requested gap around charts, pixels of a ``size`` texture (the packed gap is
            at least this).
        n_charts: number of charts.
        utilization: share of the atlas covered by charts.
    """

    uvs: np.ndarray
    uv_faces: np.ndarray
    size: int
    padding: int
    n_charts: int
    utilization: float


def chart_ids(uv_faces: np.ndarray, n_uvs: int) -> np.ndarray:
    """Charts as connected components of faces sharing a UV index.

    Args:
        uv_faces: (F, 3) int UV index per face corner.
        n_uvs: T.

    Returns:
        (F,) int64 chart id per face.
    """
    f = np.asarray(uv_faces, dtype=np.int64)
    if f.shape[0] == 0:
        return np.zeros(0, np.int64)
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    adj = sparse.coo_matrix((np.ones(rows.shape[0], np.int8), (rows, cols)), shape=(n_uvs, n_uvs))
    _, label = csgraph.connected_components(adj, directed=False)
    return label[f[:, 0]].astype(np.int64)


def unwrap(
    points: np.ndarray,
    faces: np.ndarray,
    size: int = 1024,
    padding: int = DEFAULT_PADDING,
    *,
    max_chart_fraction: float | None = DEFAULT_MAX_CHART_FRACTION,
    chart_limit_faces: int = CHART_LIMIT_FACES,
) -> UvLayout:
    """Chart and pack a mesh with xatlas.

    Args:
        points: (V, 3) float vertices (any frame).
        faces: (F, 3) int triangles.
        size: the texture size the atlas is packed for, pixels (charts are packed at most this
            big, then scaled to [0, 1], so the gap in a ``size`` texture is ≥ ``padding``).
        padding: gap around charts, pixels.
        max_chart_fraction: largest chart area as a share of the surface, for meshes with more
            than ``chart_limit_faces`` faces (unbounded charts take several times longer on 30k
            faces; on small meshes they pack much better); None = never limit.
        chart_limit_faces: face count above which ``max_chart_fraction`` applies.

    Returns:
        The `UvLayout`.

    Raises:
        RuntimeError: xatlas changed the face order (the indexed layout would be wrong).
    """
    p = np.ascontiguousarray(points, dtype=np.float32)
    f = np.ascontiguousarray(faces, dtype=np.uint32)
    chart = xatlas.ChartOptions()
    if max_chart_fraction is not None and f.shape[0] > chart_limit_faces:
        chart.max_chart_area = float(face_areas(p, f).sum()) * float(max_chart_fraction)
    pack = xatlas.PackOptions()
    pack.padding = int(padding)
    pack.resolution = int(size)
    texels_per_unit = 0.0
    for _ in range(6):
        pack.texels_per_unit = texels_per_unit
        atlas = xatlas.Atlas()
        atlas.add_mesh(p, f)
        atlas.generate(chart, pack)
        if atlas.atlas_count <= 1:
            break
        texels_per_unit = 0.8 * float(atlas.texels_per_unit)  # charts did not fit one atlas: shrink
    else:
        raise RuntimeError(f"xatlas could not pack {len(f)} faces into one {size}² atlas")
    vmap, indices, uvs = atlas[0]
    uv_faces = np.asarray(indices, dtype=np.int32).reshape(-1, 3)
    if not np.array_equal(np.asarray(vmap)[uv_faces], f.astype(np.int64)):
        raise RuntimeError("xatlas changed the face order; cannot build an indexed UV layout")
    uv = np.clip(np.asarray(uvs, dtype=np.float32), 0.0, 1.0)
    return UvLayout(
        uvs=uv,
        uv_faces=uv_faces,
        size=int(size),
        padding=int(padding),
        n_charts=int(atlas.chart_count),
        utilization=float(atlas.utilization),
    )
