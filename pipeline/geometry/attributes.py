"""Per-vertex attributes shared by the asset builders: normals, influences, sparse blendshapes.

Pure numpy; frames are whatever the caller's points are in (the asset frame: metres, Y up).
"""

from __future__ import annotations

import numpy as np

from pipeline.asset import INFLUENCES, BlendShape

SPARSE_THRESHOLD = 1e-6  # metres: offsets below this are dropped from the sparse targets


def vertex_normals(
    points: np.ndarray,
    faces: np.ndarray,
    *,
    weld: bool = False,
    unused: tuple[float, float, float] = (0.0, 1.0, 0.0),
    dtype: type = np.float32,
) -> np.ndarray:
    """Area-weighted unit vertex normals (the one implementation; the renderer uses it too).

    Args:
        points: (V, 3) float positions, any frame; normals come out in the same frame.
        faces: (F, 3) int counter-clockwise triangles.
        weld: accumulate over vertices at bit-identical positions, so a mesh whose vertices are
            split along UV seams shades without a visible seam.
        unused: the normal of a vertex no (non-degenerate) face touches.
        dtype: of the result (sums are float64 either way).

    Returns:
        (V, 3) unit normals of ``dtype``.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    fcs = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri = pts[fcs]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # |n| = 2 * area
    if weld and len(pts):
        _, group = np.unique(pts, axis=0, return_inverse=True)
        group = group.reshape(-1)
    else:
        group = np.arange(len(pts))
    n_groups = int(group.max()) + 1 if len(group) else 0
    corner = group[fcs].reshape(-1)
    acc = np.stack(
        [np.bincount(corner, weights=np.repeat(face_n[:, c], 3), minlength=n_groups) for c in range(3)],
        axis=1,
    )
    normals = acc[group] if n_groups else np.zeros((0, 3))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    out = np.where(length > 0, normals / np.where(length > 0, length, 1.0), np.asarray(unused, np.float64))
    return out.astype(dtype)


def limit_deviation(normals: np.ndarray, reference: np.ndarray, max_deg: float, cut_deg: float = 90.0) -> np.ndarray:
    """Detail normals turned back toward the surface's own normals where they stray too far.

    A deviation θ up to ``max_deg`` is kept; beyond it the kept angle falls linearly from ``max_deg``
    at ``max_deg`` to 0 at ``cut_deg`` (and stays 0 past it), so a normal that points across or
    into the surface, which no real skin detail does, shades like the geometry. Continuous in θ.

    Args:
        normals: (N, 3) detail normals (any length; zero rows become ``reference``).
        reference: (N, 3) unit geometric normals, same frame (a zero row keeps its detail normal).
        max_deg: largest deviation kept as is, degrees.
        cut_deg: deviation from which the geometric normal is used, degrees (> ``max_deg``).

    Returns:
        (N, 3) float64 unit normals.
    """
    n = np.asarray(normals, np.float64)
    g = np.asarray(reference, np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    cos = np.clip((n * g).sum(axis=1), -1.0, 1.0)
    theta = np.arccos(cos)
    lo, hi = np.radians(max_deg), np.radians(cut_deg)
    kept = np.where(theta <= lo, theta, lo * np.clip((hi - theta) / max(hi - lo, 1e-9), 0.0, 1.0))
    side = n - cos[:, None] * g
    length = np.linalg.norm(side, axis=1, keepdims=True)
    side = np.where(length > 1e-9, side / np.maximum(length, 1e-12), 0.0)
    out = g * np.cos(kept)[:, None] + side * np.sin(kept)[:, None]
    out = np.where(np.linalg.norm(g, axis=1, keepdims=True) > 0.5, out, n)  # no reference: keep the detail
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def top_influences(weights: np.ndarray, k: int = INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest influences per vertex, sorted by weight and renormalised.

    Args:
        weights: (V, J) float non-negative dense skin weights.
        k: influences to keep (≤ J).

    Returns:
        (V, k) int32 joint indices and (V, k) float32 weights (descending, rows sum to 1).
    """
    w = np.clip(np.asarray(weights, dtype=np.float64), 0.0, None)
    order = np.argsort(-w, axis=1, kind="stable")[:, :k]
    top = np.take_along_axis(w, order, axis=1)
    sums = top.sum(axis=1, keepdims=True)
    top = np.where(sums > 0, top / np.where(sums > 0, sums, 1.0), np.eye(1, k))
    return order.astype(np.int32), top.astype(np.float32)


def sparse_shape(name: str, dense: np.ndarray, group: str, threshold: float = SPARSE_THRESHOLD) -> BlendShape:
    """A sparse BlendShape from dense (V, 3) offsets (metres), keeping ≥ 1 point."""
    mag = np.linalg.norm(dense, axis=1)
    idx = np.nonzero(mag > threshold)[0]
    if idx.size == 0:
        idx = np.array([int(np.argmax(mag))])
    return BlendShape(name, dense[idx].astype(np.float32), idx.astype(np.int32), group)
