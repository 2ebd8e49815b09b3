"""Timing of the CPU renderer, for ``ganhead bench``. Speed is reported here, never asserted."""

from __future__ import annotations

import time

import numpy as np

from pipeline.render.camera import frame_head
from pipeline.render.raster import render_mesh

_PHI = (1.0 + 5.0**0.5) / 2.0


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """The regular icosahedron inscribed in the unit sphere.

    Returns:
        ``(points, faces)``: (12, 3) float64 unit vectors and (20, 3) int64 faces,
        counter-clockwise seen from outside.
    """
    p = np.array(
        [[-1, _PHI, 0], [1, _PHI, 0], [-1, -_PHI, 0], [1, -_PHI, 0],
         [0, -1, _PHI], [0, 1, _PHI], [0, -1, -_PHI], [0, 1, -_PHI],
         [_PHI, 0, -1], [_PHI, 0, 1], [-_PHI, 0, -1], [-_PHI, 0, 1]],
        dtype=np.float64,
    )  # fmt: skip
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
         [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
         [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )  # fmt: skip
    return p / np.linalg.norm(p, axis=1, keepdims=True), f


def make_icosphere(frequency: int, radius: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A geodesic (class I) icosphere: every icosahedron face cut into ``frequency**2`` triangles.

    Unlike repeated 4-way subdivision this reaches any face count ``20 * frequency**2``
    (frequency 22 gives 9,680 faces). Shared vertices are welded, so the mesh is closed.

    Args:
        frequency: subdivisions per icosahedron edge, >= 1.
        radius: sphere radius.

    Returns:
        ``(points, faces)``: (10 f^2 + 2, 3) float64 points on the sphere centred at the origin and
        (20 f^2, 3) int64 faces, counter-clockwise seen from outside.
    """
    if int(frequency) < 1:
        raise ValueError(f"make_icosphere: frequency must be >= 1, got {frequency}")
    n = int(frequency)
    base_p, base_f = icosahedron()
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = ii + jj <= n
    ii, jj = ii[keep], jj[keep]
    lattice = {(int(i), int(j)): k for k, (i, j) in enumerate(zip(ii, jj, strict=True))}
    tris = []
    for i in range(n):
        for j in range(n - i):
            tris.append((lattice[i, j], lattice[i + 1, j], lattice[i, j + 1]))
            if i + j <= n - 2:
                tris.append((lattice[i + 1, j], lattice[i + 1, j + 1], lattice[i, j + 1]))
    tris = np.asarray(tris, dtype=np.int64)
    a, b, c = (base_p[base_f[:, k]] for k in range(3))  # (20, 3) each
    pts = a[:, None] + (b - a)[:, None] * (ii[None, :, None] / n) + (c - a)[:, None] * (jj[None, :, None] / n)
    pts = pts.reshape(-1, 3)
    faces = (tris[None] + (np.arange(20) * len(ii))[:, None, None]).reshape(-1, 3)
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    _, first, inverse = np.unique(np.round(pts * 1e9), axis=0, return_index=True, return_inverse=True)
    return pts[first] * radius, inverse.reshape(-1)[faces]


def bench_render(
    repeats: int = 3, frequency: int = 22, sizes: tuple[int, ...] = (256, 512)
) -> dict[str, float | int | str]:
    """Time one render of a vertex-coloured icosphere (~10k triangles) at 256² and 512², SSAA 2x.

    Each size is rendered once to warm up, then ``repeats`` times; the best wall time is kept.
    The sphere is framed to fill 86 % of the image from a three-quarter view, as a head would be.

    Args:
        repeats: timed renders per size.
        frequency: icosphere frequency (faces = 20 * frequency**2; 22 gives 9,680).
        sizes: square image sizes in pixels.

    Returns:
        ``{"mesh", "faces", "ssaa", "repeats", "render_<size>_s" for each size}``; times in
        seconds (best of ``repeats``, one thread).
    """
    points, faces = make_icosphere(frequency, radius=0.1)
    colors = 0.5 + 0.5 * points / 0.1
    camera = frame_head(points, yaw_deg=30.0, pitch_deg=10.0)
    result: dict[str, float | int | str] = {
        "mesh": f"icosphere(frequency={frequency})",
        "faces": int(len(faces)),
        "ssaa": 2,
        "repeats": int(repeats),
    }
    for side in sizes:
        render_mesh(points, faces, vertex_colors=colors, camera=camera, size=(side, side), ssaa=2)
        best = float("inf")
        for _ in range(max(1, int(repeats))):
            t0 = time.perf_counter()
            render_mesh(points, faces, vertex_colors=colors, camera=camera, size=(side, side), ssaa=2)
            best = min(best, time.perf_counter() - t0)
        result[f"render_{side}_s"] = round(best, 4)
    return result
