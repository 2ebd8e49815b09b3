"""A tiny random FLAME-layout `HeadModel`: the tests' fast fixture and the benches' stand-in.

`ganhead bench` falls back on it while the embedded head model is not built; the tests use it
through `pipeline.testing.tiny_head`, which re-exports it. An ellipsoid with random smooth
shape/expression/pose bases and distance-based skin weights in which the jaw only influences
the lower front. Metres, Y up, face towards +Z.
"""

from __future__ import annotations

import numpy as np
import trimesh

from pipeline.model.head_model import HeadModel

JOINTS = np.array([[0.0, 0.0, 0.0], [0.0, 0.06, 0.0], [0.0, 0.09, 0.03], [0.03, 0.13, 0.07], [-0.03, 0.13, 0.07]])


def tiny_head_model(subdivisions: int = 2, seed: int = 0) -> HeadModel:
    """A random FLAME-layout model with ``10 * 4**subdivisions + 2`` vertices."""
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    unit = np.asarray(sphere.vertices)
    v = (unit * [0.075, 0.1, 0.09] + [0.0, 0.1, 0.02]).astype(np.float32)
    n_v = len(v)
    smooth = np.stack([unit[:, 0], unit[:, 1], unit[:, 2], unit[:, 0] * unit[:, 1], unit[:, 1] ** 2], axis=1)
    shapedirs = np.zeros((n_v, 3, 400), np.float32)
    shapedirs[:, :, :100] = np.einsum("vk,kcl->vcl", smooth, rng.normal(0, 0.002, (5, 3, 100)))
    shapedirs[:, :, 300:350] = np.einsum("vk,kcl->vcl", smooth, rng.normal(0, 0.001, (5, 3, 50)))
    posedirs = np.einsum("vk,kcl->vcl", smooth, rng.normal(0, 0.001, (5, 3, 36))).astype(np.float32)
    dist = np.linalg.norm(v[:, None] - JOINTS[None], axis=2)
    weights = np.exp(-((dist / 0.05) ** 2))
    jaw_region = (v[:, 1] < 0.07) & (v[:, 2] > 0.03)
    weights[:, 2] = np.where(jaw_region, weights[:, 2] + 0.5, 0.0)
    posedirs[~jaw_region, :, 9:18] = 0.0  # the jaw's correctives stay in the jaw region
    weights[:, 0] += 1e-3
    weights /= weights.sum(axis=1, keepdims=True)
    nearest = np.argsort(dist, axis=0)[:4]  # 4 nearest vertices per joint
    j_regressor = np.zeros((5, n_v), np.float32)
    for j in range(5):
        j_regressor[j, nearest[:, j]] = 0.25
    return HeadModel(
        v_template=v,
        faces=np.asarray(sphere.faces, np.int32),
        shapedirs=shapedirs,
        posedirs=posedirs,
        j_regressor=j_regressor,
        weights=weights.astype(np.float32),
        parents=np.array([-1, 0, 1, 1, 1]),
        landmarks={"head_top": int(np.argmax(v[:, 1])), "chin": int(np.argmin(v[:, 1] - v[:, 2]))},
        metadata={"source": "tiny test model"},
        source="tiny",
    )
