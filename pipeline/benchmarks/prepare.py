"""The ``prepare`` bench: winding-number labelling and a whole `prepare_dataset` run on a generated scan."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.data.prepare import PrepareSettings, prepare_dataset
from pipeline.data.scans import list_dataset
from pipeline.errors import UserError
from pipeline.model.head_model import HeadModel, load_head_model


def _bench_dataset(folder: Path, model: HeadModel, min_faces: int) -> int:
    """Write a one-scan dataset: the head model posed with a random identity, subdivided, vertex colours."""
    import torch
    import trimesh

    from pipeline.data.scans import FlameParams, save_flame_params
    from pipeline.model.flame import FlameLayer

    rng = np.random.default_rng(0)
    betas = rng.normal(0, 1, 100).astype(np.float32)
    pose = np.zeros(15, np.float32)
    pose[6] = 0.15
    with torch.no_grad():
        verts = FlameLayer(model)(torch.from_numpy(betas)[None], None, torch.from_numpy(pose)[None]).vertices[0]
    v, f = verts.numpy().astype(np.float64), np.asarray(model.faces, np.int64)
    while len(f) < min_faces:
        v, f = trimesh.remesh.subdivide(v, f)
    mesh = trimesh.Trimesh(v, f, process=False)
    colors = (np.clip(mesh.vertex_normals * 0.5 + 0.5, 0, 1) * 255).astype(np.uint8)
    mesh.visual.vertex_colors = np.concatenate([colors, np.full((len(v), 1), 255, np.uint8)], axis=1)
    scan_dir = folder / "bench"
    scan_dir.mkdir(parents=True)
    mesh.export(scan_dir / "bench.ply")
    save_flame_params(scan_dir / "bench_flame.npz", FlameParams(betas, np.zeros(50, np.float32), pose))
    (folder / "index.csv").write_text("id,identity,expression,hair_family\nbench,0,0,\n", encoding="utf-8")
    return len(f)


def bench_prepare(points: int = 100_000, min_faces: int = 100_000) -> dict[str, Any]:
    """Throughput of winding-number labelling and of a whole `prepare_dataset` run on a generated scan.

    The scan is the head model (embedded, else the tiny test model) posed with a random identity
    and subdivided to at least ``min_faces`` faces, with vertex colours. One worker.

    Returns:
        faces, points per set, labelling points/s (BVH build included), prepare points/s (all stored
        points: 2N occupancy + N surface, per second of wall time, scan loading included), seconds,
        and the seconds of a second run that reuses the cache.
    """
    import tempfile

    from pipeline.data.occupancy import WindingNumber

    try:
        model = load_head_model()
        model_name = model.source
    except UserError:
        from pipeline.model.tiny_head import tiny_head_model

        model = tiny_head_model(subdivisions=4)
        model_name = "tiny_head_model(4) (embedded model not available)"
    with tempfile.TemporaryDirectory(prefix="ganhead-bench-prepare-") as tmp:
        data_dir = Path(tmp) / "data"
        faces = _bench_dataset(data_dir, model, min_faces)
        scan = next(iter(list_dataset(data_dir).entries)).load()
        rng = np.random.default_rng(1)
        lo, hi = scan.vertices.min(axis=0), scan.vertices.max(axis=0)
        query = rng.uniform(lo, hi, size=(2 * points, 3))
        t0 = time.perf_counter()
        WindingNumber(scan.vertices, scan.faces).inside(query)
        label_s = time.perf_counter() - t0
        settings = PrepareSettings(points=points)
        t0 = time.perf_counter()
        first = prepare_dataset(data_dir, Path(tmp) / "cache", settings, workers=1, head_model=model, progress=False)
        prepare_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        prepare_dataset(data_dir, Path(tmp) / "cache", settings, workers=1, head_model=model, progress=False)
        reuse_s = time.perf_counter() - t0
    if first.skipped:
        raise RuntimeError(f"bench scan was skipped: {first.skipped[0].line}")
    return {
        "head_model": model_name,
        "faces": int(faces),
        "points_per_set": int(points),
        "label_points": int(2 * points),
        "label_s": round(label_s, 3),
        "label_points_per_s": round(2 * points / label_s),
        "prepare_points": int(3 * points),
        "prepare_s": round(prepare_s, 3),
        "prepare_points_per_s": round(3 * points / prepare_s),
        "reuse_s": round(reuse_s, 3),
    }
