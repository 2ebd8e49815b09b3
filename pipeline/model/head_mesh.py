"""Posed head meshes and simple colours for looking at the head model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from pipeline.atomic import atomic_path
from pipeline.errors import UserError
from pipeline.model.flame import FlameLayer
from pipeline.model.head_model import HeadModel
from pipeline.model.head_params import HeadParams


def posed_vertices(layer: FlameLayer, params: list[HeadParams]) -> np.ndarray:
    """(B, V, 3) float32 posed vertices, metres, head-model frame, for a batch of parameters."""
    betas = torch.from_numpy(np.stack([p.betas for p in params]))
    expression = torch.from_numpy(np.stack([p.expression for p in params]))
    pose = torch.from_numpy(np.stack([p.pose for p in params]))
    with torch.no_grad():
        return layer(betas, expression, pose).vertices.numpy()


def vertex_colors(model: HeadModel, skin_tone: np.ndarray) -> np.ndarray:
    """(V, 3) float32 linear-ish RGB in [0, 1]: skin, pinker lips, white eyes with a dark iris."""
    n_v = model.n_vertices
    colors = np.tile(np.asarray(skin_tone, np.float32), (n_v, 1))
    v = model.v_template
    lips = [model.landmarks[k] for k in ("upper_lip", "lower_lip") if k in model.landmarks]
    if lips:
        centre = v[lips].mean(axis=0)
        width = (
            0.5 * float(np.linalg.norm(v[model.landmarks["mouth_left"]] - v[model.landmarks["mouth_right"]]))
            if {"mouth_left", "mouth_right"} <= model.landmarks.keys()
            else 0.025
        )
        d = (v - centre) / np.array([width * 1.1, 0.012, 0.02])
        mask = np.exp(-(np.sum(d**2, axis=1) ** 2))[:, None]
        colors = colors * (1 - 0.45 * mask) + np.array([0.62, 0.28, 0.30], np.float32) * 0.45 * mask
    if model.part_ids is not None:
        for side in ("left_eye", "right_eye"):
            if side not in model.part_names:
                continue
            idx = np.nonzero(model.part_ids == model.part_names.index(side))[0]
            eye = v[idx]
            front = eye[:, 2] - eye[:, 2].max()
            radius = float(np.ptp(eye[:, 1])) / 2 or 0.012
            iris = np.clip(1.0 + front / (0.35 * radius), 0.0, 1.0)[:, None]
            white = np.array([0.92, 0.90, 0.88], np.float32)
            colors[idx] = white * (1 - iris) + np.array([0.25, 0.16, 0.10], np.float32) * iris
    return np.clip(colors, 0.0, 1.0)


def write_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write a static mesh as .ply or .obj (trimesh), atomically.

    Args:
        vertices: (V, 3) float metres; faces: (F, 3) int; colors: (V, 3) float in [0, 1] or None.
    """
    import trimesh

    suffix = path.suffix.lower()
    if suffix not in (".ply", ".obj"):
        raise UserError(f"{path}: unsupported mesh format {suffix!r} (expected .ply, .obj or .usda)")
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if colors is not None:
        mesh.visual.vertex_colors = np.concatenate(
            [np.round(colors * 255), np.full((len(colors), 1), 255)], axis=1
        ).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=suffix) as tmp:
        mesh.export(tmp)  # trimesh picks the format from the suffix
    return path
