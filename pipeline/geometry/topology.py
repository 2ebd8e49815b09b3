"""Mesh topology operations (pure numpy; any frame)."""

from __future__ import annotations

import numpy as np

_KEY_LIMIT = 2**62  # row keys stay below this, so int64 arithmetic cannot overflow


def unique_rows(
    rows: np.ndarray, *, return_inverse: bool = False, return_counts: bool = False
) -> np.ndarray | tuple[np.ndarray, ...]:
    """``np.unique(rows, axis=0, ...)`` for (N, K) non-negative integer rows (edges, faces), faster.

    Each row becomes one int64 key in mixed radix (lexicographic order is kept), so a 1-D sort
    replaces numpy's row-wise structured sort; results are identical, in the same order. Rows with
    negative entries or keys that would not fit in int64 take numpy's own path.

    Returns:
        unique (U, K) int64 rows, then the (N,) inverse and the (U,) counts when asked for.
    """
    r = np.asarray(rows, dtype=np.int64)
    n, k = r.shape if r.ndim == 2 else (r.shape[0], 1)
    r = r.reshape(n, k)
    base = int(r.max()) + 1 if n else 1
    if n == 0 or r.min() < 0 or base**k >= _KEY_LIMIT:
        out = np.unique(r, axis=0, return_inverse=return_inverse, return_counts=return_counts)
        if isinstance(out, tuple) and return_inverse:
            out = (out[0], out[1].reshape(-1), *out[2:])
        return out
    key = r[:, 0].copy()
    for col in range(1, k):
        key *= base
        key += r[:, col]
    result = np.unique(key, return_inverse=return_inverse, return_counts=return_counts)
    keys = result[0] if isinstance(result, tuple) else result
    unique = np.empty((len(keys), k), np.int64)
    for col in range(k - 1, -1, -1):
        unique[:, col] = keys % base
        keys = keys // base
    if not isinstance(result, tuple):
        return unique
    return (unique, *(x.reshape(-1) for x in result[1:]))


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
    _, inverse, counts = unique_rows(key, return_inverse=True, return_counts=True)
    boundary = edges[counts[inverse] == 1]  # directed as in their face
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
