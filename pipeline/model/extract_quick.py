"""A quick canonical mesh of one avatar, for ``ganhead sample`` / ``ganhead fit`` previews.

G's occupancy logit is meshed by the pipeline's one extractor (`pipeline.geometry.extract.
extract_surface`, the ``extract`` stage's), here densely over a box of the model frame (default
[−1, 1]³, the feature volume's extent) at a modest resolution (64–96³), without autograd; every
vertex gets T's colour, queried with N's feature and the canonical pose (jaw 0.2 rad, ψ = 0).
Components follow the extractor's rule: the head component, plus the components around an eye
joint (the eyeballs); blobs a model leaves in empty space are dropped (``parts="all"`` keeps every
component). A surface cut by the box is closed on its faces.

Frames: with ``betas`` None the mesh lives in the **neutral** space (β = 0, where G is defined),
the natural frame of a sampled avatar; with ``betas`` it lives in the subject's
**canonical-with-β** space (points go through D first), the frame of a fitted scan. Vertices
are returned in model units; ``ModelFrame.to_metres`` maps them to the head model's metres.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from pipeline.atomic import atomic_write_bytes
from pipeline.errors import WorkFailed
from pipeline.model.flame import canonical_pose
from pipeline.model.ganhead import GANHead, LatentCodes
from pipeline.model.presets import N_EXPRESSION

DEFAULT_RESOLUTION = 80
DEFAULT_CHUNK = 65_536


@dataclass
class QuickMesh:
    """A triangle mesh with vertex colours.

    Attributes:
        vertices: (V, 3) float32 model-frame points (neutral, or canonical-with-β when extracted with β).
        faces: (F, 3) int64 triangles, wound outwards.
        normals: (V, 3) float32 unit outward normals from the occupancy gradient.
        colors: (V, 3) uint8 RGB from T (its [−1, 1] output mapped to [0, 255]).
        resolution: grid samples per axis.
        evaluations: occupancy network evaluations spent on the grid.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    resolution: int
    evaluations: int


def grid_points(resolution: int, lo: float = -1.0, hi: float = 1.0) -> torch.Tensor:
    """(R³, 3) float32 grid, ``indexing="ij"`` order (x slowest), spanning [lo, hi] per axis."""
    axis = torch.linspace(lo, hi, resolution, dtype=torch.float32)
    gx, gy, gz = torch.meshgrid(axis, axis, axis, indexing="ij")
    return torch.stack([gx, gy, gz], dim=-1).reshape(-1, 3)


@torch.no_grad()
def evaluate_grid(fn: Callable[[torch.Tensor], torch.Tensor], points: torch.Tensor, chunk: int) -> torch.Tensor:
    """Apply ``fn`` ((1, K, 3) → (1, K)) to (N, 3) points in chunks; (N,) float32 CPU result."""
    out = [fn(points[None, s : s + chunk])[0].float().cpu() for s in range(0, points.shape[0], chunk)]
    return torch.cat(out) if out else torch.zeros(0)


@torch.no_grad()
def extract_quick(
    model: GANHead,
    codes: LatentCodes,
    betas: torch.Tensor | None = None,
    resolution: int = DEFAULT_RESOLUTION,
    bounds: tuple[float, float] = (-1.0, 1.0),
    chunk: int = DEFAULT_CHUNK,
    parts: Literal["head", "all"] = "head",
) -> QuickMesh:
    """Extract the canonical mesh of one avatar with vertex colours.

    Args:
        model: a trained GANHead (any device).
        codes: (1, n) codes of the avatar.
        betas: (1, 100) identity β for a canonical-with-β mesh (through D); None = neutral space.
        resolution: grid samples per axis (64–96 is a quick preview).
        bounds: (lo, hi) of the cubic box, model units.
        chunk: points per network call.
        parts: ``"head"`` keeps the head component and the eyeballs, ``"all"`` every component.

    Returns:
        `QuickMesh` in model units.

    Raises:
        WorkFailed: the occupancy has no 0 crossing in the box (nothing to extract).
    """
    from pipeline.geometry.attributes import vertex_normals
    from pipeline.geometry.extract import Grid, extract_surface

    if resolution < 8:
        raise ValueError(f"resolution {resolution}: expected ≥ 8")
    device = next(model.parameters()).device
    z_shape = codes.z_shape.to(device)
    volume = model.feature_volume(z_shape)
    beta = betas.to(device) if betas is not None else None

    def logits(x: torch.Tensor) -> torch.Tensor:
        x = x.to(device)
        if beta is None:
            return model.occupancy(x, volume).logit
        return model.canonical_occupancy(x, beta, volume).logit

    def occupancy(points: np.ndarray) -> np.ndarray:
        return evaluate_grid(logits, torch.from_numpy(np.asarray(points, np.float32)), chunk).numpy()

    lo, hi = bounds
    grid = Grid((lo, lo, lo), hi - lo, resolution - 1)
    anchors = _eye_anchors(model, betas) if parts == "head" else None
    surface = extract_surface(
        occupancy, grid, dense=True, anchors=anchors, drop_unanchored=parts == "head", min_part_fraction=0.0
    )
    if surface.faces.shape[0] == 0:
        raise WorkFailed(f"the occupancy field has no surface in [{lo}, {hi}]³")
    verts = np.clip(surface.points, lo, hi).astype(np.float32)
    faces = surface.faces.astype(np.int64)
    colors = vertex_colors(model, codes, torch.from_numpy(verts), betas, chunk)
    return QuickMesh(
        vertices=verts,
        faces=faces,
        normals=vertex_normals(verts, faces).astype(np.float32),
        colors=colors,
        resolution=resolution,
        evaluations=int(surface.n_evaluations),
    )


def _eye_anchors(model: GANHead, betas: torch.Tensor | None) -> dict[str, np.ndarray]:
    """The canonical eye joints (model frame): the eyeball components the extractor keeps."""
    ref = model.deformer.flame.v_template
    beta = torch.zeros(1, 100) if betas is None else betas.detach()
    beta = beta.to(device=ref.device, dtype=ref.dtype)
    joints = model.deformer.flame(beta, None, canonical_pose(1, ref.dtype).to(ref.device)).joints[0]
    eyes = joints[3:5].cpu().numpy().astype(np.float64)  # FLAME joints: root, neck, jaw, left eye, right eye
    return {"left_eye": eyes[0], "right_eye": eyes[1]}


@torch.no_grad()
def vertex_colors(
    model: GANHead,
    codes: LatentCodes,
    points: torch.Tensor,
    betas: torch.Tensor | None = None,
    chunk: int = DEFAULT_CHUNK,
) -> np.ndarray:
    """T's colour at canonical points, in the canonical pose (jaw 0.2 rad, ψ = 0).

    Args:
        model: the model.
        codes: (1, n) codes.
        points: (V, 3) model-frame points (neutral, or canonical-with-β when ``betas`` is given).
        betas: (1, 100) β, or None for neutral points.
        chunk: points per network call.

    Returns:
        (V, 3) uint8 RGB.
    """
    device = next(model.parameters()).device
    dtype = next(model.parameters()).dtype
    z_shape, z_detail, z_color = (t.to(device) for t in (codes.z_shape, codes.z_detail, codes.z_color))
    volume = model.feature_volume(z_shape)
    thetas = torch.cat([canonical_pose(1, dtype), torch.zeros(1, N_EXPRESSION, dtype=dtype)], dim=-1).to(device)
    out = []
    for s in range(0, points.shape[0], chunk):
        x = points[None, s : s + chunk].to(device=device, dtype=dtype)
        x_n = model.neutral(x, betas.to(device)) if betas is not None else x
        occ = model.occupancy(x_n, volume)
        nrm = model.normal(x_n, z_detail, occ.feature)
        rgb = model.color(x_n, z_color, thetas, occ.feature, nrm.feature)[0]
        out.append(rgb.float().cpu())
    rgb = torch.cat(out) if out else torch.zeros(0, 3)
    return np.clip(np.round((rgb.numpy() + 1.0) * 127.5), 0, 255).astype(np.uint8)


def write_ply(path: str | Path, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray) -> Path:
    """Write a binary PLY with RGBA vertex colours, atomically.

    Args:
        path: destination ``.ply``.
        vertices: (V, 3) float points (any frame; the caller says which).
        faces: (F, 3) int triangles.
        colors: (V, 3) uint8 RGB.
    """
    import trimesh

    path = Path(path)
    rgba = np.concatenate([colors.astype(np.uint8), np.full((len(colors), 1), 255, np.uint8)], axis=1)
    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), vertex_colors=rgba, process=False)
    data = mesh.export(file_type="ply", encoding="binary")
    return atomic_write_bytes(path, data)
