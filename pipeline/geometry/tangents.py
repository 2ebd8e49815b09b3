"""Split vertices at UV seams and MikkTSpace-style tangents (glTF export and the normal-map bake share them).

Pure numpy. Frames: points and normals in the asset frame (metres, Y up, +Z forward); UVs in the
asset convention (origin bottom-left, V up) unless stated otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SeamSplit:
    """The glTF vertex set: one vertex per distinct (point, uv) pair used by a face corner.

    Attributes:
        source: (N,) int64 index of the source point of every glTF vertex (ascending).
        uv_index: (N,) int64 index into the source ``uvs`` of every glTF vertex.
        faces: (F, 3) int64 triangle indices into the glTF vertices, same face order and winding.
    """

    source: np.ndarray
    uv_index: np.ndarray
    faces: np.ndarray

    @property
    def n_vertices(self) -> int:
        return int(self.source.shape[0])


def split_seams(faces: np.ndarray, uv_faces: np.ndarray, n_uvs: int) -> SeamSplit:
    """Split vertices so that every glTF vertex has exactly one UV.

    Points used by faces with different UV indices (UV seams) become several vertices; points no
    face uses are dropped. The result is deterministic: vertices are ordered by (point, uv).

    Args:
        faces: (F, 3) int triangle indices into the points.
        uv_faces: (F, 3) int indices into the UVs, per face corner.
        n_uvs: number of UVs (T).

    Returns:
        The `SeamSplit` mapping.
    """
    corners_p = np.asarray(faces, dtype=np.int64).reshape(-1)
    corners_t = np.asarray(uv_faces, dtype=np.int64).reshape(-1)
    key = corners_p * max(int(n_uvs), 1) + corners_t
    unique, inverse = np.unique(key, return_inverse=True)
    return SeamSplit(
        source=unique // max(int(n_uvs), 1),
        uv_index=unique % max(int(n_uvs), 1),
        faces=inverse.reshape(-1, 3).astype(np.int64),
    )


def _unit_or(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=1, keepdims=True)
    ok = length[:, 0] > 1e-20
    out = np.empty_like(v)
    out[ok] = v[ok] / length[ok]
    out[~ok] = fallback
    return out


def _any_perpendicular(n: np.ndarray) -> np.ndarray:
    """(N, 3) unit vectors perpendicular to the unit vectors ``n``."""
    axis = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t = axis - n * np.sum(axis * n, axis=1, keepdims=True)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def vertex_tangents(points: np.ndarray, normals: np.ndarray, uvs: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-vertex tangents with handedness, following MikkTSpace's construction.

    For every face corner the face's dP/du and dP/dv are projected into the plane of the
    corner's vertex normal, normalised and accumulated with the corner's angle as weight (as
    MikkTSpace does); the vertex tangent is the normalised sum, orthogonal to the normal, and
    ``w`` = sign(dot(cross(n, t), b)). glTF defines the bitangent as ``cross(normal, tangent.xyz)
    * w`` and its normal maps as +Y up (OpenGL), which is this V-up construction: compute it with
    the asset's V-up UVs, before flipping V for glTF.

    Args:
        points: (V, 3) float positions, asset frame.
        normals: (V, 3) float unit vertex normals.
        uvs: (V, 2) float per-vertex UVs (one UV per vertex: split seams first), V up.
        faces: (F, 3) int triangles.

    Returns:
        (V, 4) float32: unit tangent xyz and w = +1 or -1. Vertices whose faces have degenerate
        UVs get an arbitrary unit tangent perpendicular to the normal and w = +1.
    """
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    uv = np.asarray(uvs, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    e1 = p[faces[:, 1]] - p[faces[:, 0]]
    e2 = p[faces[:, 2]] - p[faces[:, 0]]
    d1 = uv[faces[:, 1]] - uv[faces[:, 0]]
    d2 = uv[faces[:, 2]] - uv[faces[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1e-20
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)[:, None]
    dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * inv  # (F, 3)
    dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * inv
    # MikkTSpace keeps the orientation of a mirrored chart in the sign only.
    t_acc = np.zeros_like(p)
    b_acc = np.zeros_like(p)
    for k in range(3):
        vi = faces[:, k]
        a = p[faces[:, (k + 1) % 3]] - p[vi]
        b = p[faces[:, (k + 2) % 3]] - p[vi]
        cos = np.sum(a * b, axis=1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-30)
        angle = np.arccos(np.clip(cos, -1.0, 1.0))[:, None] * ok[:, None]
        nv = n[vi]
        tp = dpdu - nv * np.sum(dpdu * nv, axis=1, keepdims=True)
        bp = dpdv - nv * np.sum(dpdv * nv, axis=1, keepdims=True)
        tp /= np.maximum(np.linalg.norm(tp, axis=1, keepdims=True), 1e-30)
        bp /= np.maximum(np.linalg.norm(bp, axis=1, keepdims=True), 1e-30)
        np.add.at(t_acc, vi, tp * angle)
        np.add.at(b_acc, vi, bp * angle)
    t = t_acc - n * np.sum(t_acc * n, axis=1, keepdims=True)
    length = np.linalg.norm(t, axis=1)
    good = length > 1e-12
    t[good] /= length[good, None]
    t[~good] = _any_perpendicular(n[~good]) if np.any(~good) else t[~good]
    w = np.where(np.sum(np.cross(n, t) * b_acc, axis=1) < 0.0, -1.0, 1.0)
    w[~good] = 1.0
    return np.concatenate([t, w[:, None]], axis=1).astype(np.float32)
