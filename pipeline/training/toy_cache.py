"""A tiny dataset and prepared cache built from a head model, for tests and ``bench_train``.

Each toy scan is the head model itself, posed by FLAME with a random β, ψ and a small neck/jaw
pose, written as a vertex-coloured PLY with its ``<id>_flame.npz`` (the dataset contract of
`pipeline.data`), then run through the real ``ganhead data prepare`` code
(`pipeline.data.prepare.prepare_dataset`), so the cache has exactly the production format.
Colours are a smooth function of the template position, so T can learn them.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from pipeline.model.head_model import HeadModel
from pipeline.model.presets import SMALL, GeneratorSpec, MLPSpec, Preset, RootFindingSpec
from pipeline.training.dataset import SamplingSpec


def template_colors(model: HeadModel) -> np.ndarray:
    """(V, 3) uint8 RGB: a smooth pattern over the template (metres, Y up)."""
    v = model.v_template.astype(np.float64)
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    size = float((v.max(axis=0) - v.min(axis=0)).max())
    u = (v - centre) / size
    rgb = 0.5 + 0.35 * np.stack([np.sin(6 * u[:, 0]), np.cos(5 * u[:, 1]), np.sin(4 * u[:, 2] + 1)], axis=1)
    return np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)


def write_toy_dataset(root: str | Path, model: HeadModel, n_scans: int = 2, seed: int = 0, subdivide: int = 1) -> Path:
    """Write ``n_scans`` posed copies of the head model as a dataset folder.

    Args:
        root: the dataset folder to create (``index.csv`` + ``<id>/<id>.ply`` + ``<id>_flame.npz``).
        model: the head model (metres).
        n_scans: number of scans.
        seed: seed of the FLAME parameters.
        subdivide: midpoint subdivisions of each mesh (more faces, same surface).

    Returns:
        The dataset folder.
    """
    import torch
    import trimesh

    from pipeline.data.scans import FlameParams, save_flame_params
    from pipeline.model.flame import CANONICAL_JAW, FlameLayer

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    layer = FlameLayer(model)
    colors = template_colors(model)
    rows = ["id,identity,expression,hair_family"]
    for i in range(n_scans):
        rng = np.random.default_rng([seed, i])
        betas = rng.normal(0.0, 1.0, 100).astype(np.float32)
        expression = rng.normal(0.0, 0.5, 50).astype(np.float32)
        pose = np.zeros(15, np.float32)
        pose[3:6] = rng.uniform(-0.1, 0.1, 3)  # neck
        pose[6] = CANONICAL_JAW + rng.uniform(-0.1, 0.15)  # jaw
        with torch.no_grad():
            verts = layer(
                torch.from_numpy(betas)[None], torch.from_numpy(expression)[None], torch.from_numpy(pose)[None]
            )
        v = verts.vertices[0].numpy().astype(np.float64)
        f = np.asarray(model.faces, np.int64)
        c = colors.astype(np.float64)
        for _ in range(subdivide):
            v, f, c = _subdivide(v, f, c)
        mesh = trimesh.Trimesh(v, f, process=False)
        rgba = np.concatenate([np.round(c).astype(np.uint8), np.full((len(v), 1), 255, np.uint8)], axis=1)
        mesh.visual.vertex_colors = rgba
        scan_id = f"toy{i:03d}"
        folder = root / scan_id
        folder.mkdir(exist_ok=True)
        mesh.export(folder / f"{scan_id}.ply")
        save_flame_params(folder / f"{scan_id}_flame.npz", FlameParams(betas, expression, pose))
        rows.append(f"{scan_id},{i},0,")
    (root / "index.csv").write_text("\n".join(rows) + "\n", encoding="utf-8")
    return root


def _subdivide(v: np.ndarray, f: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One midpoint subdivision carrying the per-vertex colours (linearly interpolated)."""
    import trimesh

    v2, f2, attributes = trimesh.remesh.subdivide(v, f, vertex_attributes={"color": c})
    return v2, f2, attributes["color"]


def build_toy_cache(
    folder: str | Path, model: HeadModel, n_scans: int = 2, points: int = 2000, seed: int = 0, subdivide: int = 1
) -> Path:
    """Write a toy dataset under ``folder/data`` and prepare it into ``folder/cache``.

    Args:
        folder: parent folder (created).
        model: the head model.
        n_scans: number of scans.
        points: N per set of the prepared samples.
        seed: seed of the FLAME parameters and of prepare.
        subdivide: midpoint subdivisions of each scan mesh.

    Returns:
        The cache folder.

    Raises:
        RuntimeError: a toy scan was skipped by prepare.
    """
    from pipeline.data.prepare import PrepareSettings, prepare_dataset

    folder = Path(folder)
    data = write_toy_dataset(folder / "data", model, n_scans, seed, subdivide)
    result = prepare_dataset(
        data, folder / "cache", PrepareSettings(points=points, seed=seed), workers=1, head_model=model, progress=False
    )
    if result.skipped:
        raise RuntimeError(f"toy scan skipped by prepare: {result.skipped[0].line}")
    return folder / "cache"


def tiny_preset() -> Preset:
    """The ``small`` preset's structure with every size shrunk: for tests and quick checks on CPU."""
    return dataclasses.replace(
        SMALL,
        name="tiny",
        dim_shape=8,
        dim_detail=4,
        dim_color=4,
        generator=GeneratorSpec(base_channels=8, base_size=(2, 4, 4), n_blocks=2, min_channels=4),
        occupancy=MLPSpec(
            width=32, depth=3, multires=2, skip_in=(3,), activation="relu", geometric_init=True, init_bias=1.0
        ),
        normal=MLPSpec(width=16, depth=2, multires=2, activation="relu"),
        color=MLPSpec(width=16, depth=2, multires=2, activation="relu"),
        bases=MLPSpec(width=16, depth=3, activation="silu", feature_layer=1),
        deshape=MLPSpec(width=16, depth=2, activation="silu"),
        roots=RootFindingSpec(max_steps=8, max_steps_fine=5),
    )


TINY_SAMPLING = SamplingSpec(near=160, uniform=20, surface=160)
"""Points per step for tests: the reference's 8 : 1 near-surface : uniform ratio, 12× fewer."""
