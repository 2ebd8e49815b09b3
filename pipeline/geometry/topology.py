"""Mesh topology operations (pure numpy; any frame)."""

from __future__ import annotations

import numpy as np


def close_boundary_loops(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Close every boundary loop of a mesh with a fan to the loop's centroid.

    Args:
        vertices: (V, 3) float positions.
        faces: (F, 3) int triangles (consistently oriented).

    Returns:
        (vertices (V + L, 3), faces (F + Σ loop lengths, 3)) with one new vertex per loop, the fan
        oriented consistently with the rest of the mesh.
    """
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = edges[counts[inverse.ravel()] == 1]  # directed as in their face
    if len(boundary) == 0:
        return vertices, faces
    nxt = {int(a): int(b) for a, b in boundary}
    new_v, new_f = [vertices], [faces]
    n_v = len(vertices)
    seen: set[int] = set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = nxt[start]
        while cur != start and cur in nxt and cur not in seen:
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        centre = vertices[loop].mean(axis=0)
        idx = np.array(loop)
        # a face's boundary edge runs a -> b; the fan triangle must traverse it b -> a
        fan = np.stack([np.roll(idx, -1), idx, np.full(len(idx), n_v)], axis=1)
        new_v.append(centre[None])
        new_f.append(fan)
        n_v += 1
    return np.concatenate(new_v), np.concatenate(new_f)
