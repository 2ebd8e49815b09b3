"""Topology facts of a triangle mesh that third-party validators check: zero-area faces, manifold
edges and vertices, boundaries, winding, and how far vertex normals are from the geometry's.

Pure numpy + scipy, any frame and unit (areas are in the square of the points' unit). The
exporters use these to clean what they write (`exporters.mesh_clean`) and ``ganhead validate``
uses the same functions to check it (`pipeline.validation.rules_topology`), so the two agree.

Definitions (those of the Omniverse Asset Validator's ``ManifoldChecker`` and of most DCCs):

- a **non-manifold edge** is shared by more than two faces;
- a **non-manifold vertex** is one whose faces do not form a single fan: walking from face to
  face across the vertex's manifold edges does not reach all of them (a "bowtie");
- a **boundary edge** belongs to one face only (the mesh is open there);
- the **winding** is inconsistent where the two faces of an edge traverse it the same way.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from pipeline.geometry.topology import unique_rows

ZERO_AREA = 1e-14  # m²: a face at or below this area counts as zero-area (a triangle of ~0.1 µm sides)
NORMAL_TOLERANCE_DEG = 5.0  # authored vertex normals may differ this much from the area-weighted ones


def face_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) float64 triangle areas (float64 arithmetic on the given points)."""
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri = p[f]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def degenerate_faces(points: np.ndarray, faces: np.ndarray, min_area: float = ZERO_AREA) -> np.ndarray:
    """(F,) bool: faces that repeat a vertex index or whose area is at most ``min_area``."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    return repeated | (face_areas(points, f) <= min_area)


def _edge_groups(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Directed edge instances grouped by undirected edge.

    Returns:
        directed (3F, 2) int64 edges (instance ``3f + k`` runs from corner k to corner k+1 of face f),
        inverse (3F,) index of each instance's undirected edge, counts (E,) instances per edge.
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    directed = np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2)
    if len(directed) == 0:
        return directed, np.zeros(0, np.int64), np.zeros(0, np.int64)
    _, inverse, counts = unique_rows(np.sort(directed, axis=1), return_inverse=True, return_counts=True)
    return directed, inverse, counts


def nonmanifold_edges(faces: np.ndarray) -> np.ndarray:
    """(K, 2) int64 sorted vertex pairs of the edges shared by more than two faces."""
    directed, inverse, counts = _edge_groups(faces)
    if len(directed) == 0:
        return np.zeros((0, 2), np.int64)
    bad = np.nonzero(counts > 2)[0]
    first = np.full(len(counts), -1, np.int64)
    first[inverse[::-1]] = np.arange(len(inverse))[::-1]
    return np.sort(directed[first[bad]], axis=1)


def boundary_edges(faces: np.ndarray) -> np.ndarray:
    """(B, 2) int64 directed edges (as in their face) that belong to one face only."""
    directed, inverse, counts = _edge_groups(faces)
    if len(directed) == 0:
        return directed
    return directed[counts[inverse] == 1]


def inconsistent_winding(faces: np.ndarray) -> int:
    """How many two-face edges are traversed in the same direction by both faces."""
    directed, inverse, counts = _edge_groups(faces)
    if len(directed) == 0:
        return 0
    forward = (directed[:, 0] < directed[:, 1]).astype(np.int64)
    per_edge = np.bincount(inverse, weights=forward, minlength=len(counts))
    two = counts == 2
    return int(np.sum(two & ((per_edge == 0) | (per_edge == 2))))


def vertex_fans(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which fan around its vertex every face corner lies in.

    Corners ``3f + k`` of one vertex are joined when their faces share a manifold (two-face) edge
    through that vertex; each connected group is one fan.

    Returns:
        vertex (3F,) int64 of each corner and fan (3F,) int64 label of its fan (labels are global).
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n_corners = 3 * len(f)
    vertex = f.reshape(-1)
    directed, inverse, counts = _edge_groups(f)
    if n_corners == 0:
        return vertex, np.zeros(0, np.int64)
    manifold = np.nonzero(counts[inverse] == 2)[0]
    order = manifold[np.argsort(inverse[manifold], kind="stable")]
    i, j = order[0::2], order[1::2]  # the two instances of each manifold edge
    # instance 3f+k covers corners 3f+k (its start) and 3f+(k+1)%3 (its end)
    start_i, end_i = i, 3 * (i // 3) + (i % 3 + 1) % 3
    start_j, end_j = j, 3 * (j // 3) + (j % 3 + 1) % 3
    same = directed[i, 0] == directed[j, 0]
    a = np.concatenate([start_i, end_i])
    b = np.concatenate([np.where(same, start_j, end_j), np.where(same, end_j, start_j)])
    graph = sparse.coo_matrix((np.ones(len(a)), (a, b)), shape=(n_corners, n_corners))
    _, labels = connected_components(graph, directed=False)
    return vertex, labels.astype(np.int64)


def nonmanifold_vertices(faces: np.ndarray) -> np.ndarray:
    """(K,) int64 sorted vertices whose faces form more than one fan."""
    vertex, fan = vertex_fans(faces)
    if len(vertex) == 0:
        return np.zeros(0, np.int64)
    pairs = unique_rows(np.stack([vertex, fan], axis=1))
    v, n = np.unique(pairs[:, 0], return_counts=True)
    return v[n > 1]


def normal_deviation_deg(points: np.ndarray, faces: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(V,) float64 angle in degrees between each vertex normal and the area-weighted normal of its faces.

    Vertices no face uses, and vertices whose faces cancel out (zero area-weighted normal), get 0.
    """
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri = p[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    g = np.zeros_like(p)
    for k in range(3):
        np.add.at(g, f[:, k], fn)
    n = np.asarray(normals, dtype=np.float64)
    lg = np.linalg.norm(g, axis=1)
    ln = np.linalg.norm(n, axis=1)
    ok = (lg > 0) & (ln > 0)
    cos = np.ones(len(p))
    cos[ok] = np.einsum("ij,ij->i", g[ok], n[ok]) / (lg[ok] * ln[ok])
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
