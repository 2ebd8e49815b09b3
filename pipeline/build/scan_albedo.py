"""Fit mode keeps the scan's likeness: albedo and detail normals projected from the scan itself.

The fitted avatar's canonical surface is posed into the scan's pose by the model's own learned
skinning (D, C, FLAME bones at the fitted β, ψ, θ); each posed vertex takes the colour and
normal of the scan's surface around it (``SCAN_NEIGHBOURS`` nearest of the dense colour samples
the fit stage keeps, inverse-distance weighted). Normals are turned back into the canonical
space by the inverse of the skinning rotation there. Vertices farther than `MAX_DISTANCE_M`
from the scan (what the scan does not show, such as the inside of the mouth) keep the model's
colour and normal, with a soft transition over `BLEND_M`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

SCAN_SAMPLES = 400_000  # colour samples kept from a fitted scan
SCAN_NEIGHBOURS = 4
MAX_DISTANCE_M = 0.004
BLEND_M = 0.002
CHUNK = 65_536


@dataclass
class ScanSamples:
    """Dense samples of a scan's surface in its own pose (the head model's metres).

    Attributes:
        points: (N, 3) float32.
        colors: (N, 3) uint8 sRGB.
        normals: (N, 3) float32 unit outward normals.
    """

    points: np.ndarray
    colors: np.ndarray
    normals: np.ndarray

    @functools.cached_property
    def tree(self) -> cKDTree:
        """A k-d tree of ``points`` (float64), built once for every query of these samples."""
        return cKDTree(np.asarray(self.points, np.float64))


def scan_samples(scan: object, count: int = SCAN_SAMPLES, seed: int = 0) -> ScanSamples:
    """Area-uniform samples of a loaded scan (`pipeline.data.scans.Scan`) with its colours and normals."""
    from pipeline.data.occupancy import face_areas_normals, sample_surface
    from pipeline.data.prepare import sample_colors

    rng = np.random.default_rng(seed)
    v, f = scan.vertices, scan.faces  # type: ignore[attr-defined]
    points, face, bary = sample_surface(v, f, count, rng)
    _, normals = face_areas_normals(v, f)
    colors = sample_colors(scan, face, bary)  # type: ignore[arg-type]
    if colors is None:
        colors = np.full((len(points), 3), 0.5)
    return ScanSamples(
        points=points.astype(np.float32),
        colors=np.round(np.clip(colors, 0, 1) * 255).astype(np.uint8),
        normals=normals[face].astype(np.float32),
    )


@torch.no_grad()
def project_scan(
    model: object,
    betas: np.ndarray,
    expression: np.ndarray,
    pose: np.ndarray,
    points: np.ndarray,
    model_colors: np.ndarray,
    model_normals: np.ndarray,
    samples: ScanSamples,
    color_distance: float = MAX_DISTANCE_M,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Colours and detail normals of canonical surface vertices taken from the scan.

    Args:
        model: the `GANHead`.
        betas, expression, pose: the fitted (100,), (50,), (15,) FLAME parameters.
        points: (V, 3) float canonical-with-β vertices, model frame.
        model_colors: (V, 3) float the model's colours there, [0, 1].
        model_normals: (V, 3) float its detail normals (canonical space).
        samples: the scan's colour samples (`scan_samples`).
        color_distance: metres from the scan up to which a vertex takes the scan's colour (normals:
            always `MAX_DISTANCE_M`); a fitted surface laid onto the scan takes it farther, so what the
            scan does not show (below its cut, inside the mouth) continues the scan's colours.

    Returns:
        (V, 3) float32 colours in [0, 1], (V, 3) float32 unit normals, and the fraction of vertices
        that took the scan's values.
    """
    gm = model  # a GANHead
    subject = gm.subject(  # type: ignore[attr-defined]
        torch.as_tensor(betas, dtype=torch.float32)[None],
        torch.as_tensor(expression, dtype=torch.float32)[None],
        torch.as_tensor(pose, dtype=torch.float32)[None],
    )
    x = torch.as_tensor(np.asarray(points, np.float32))
    posed, rotations = [], []
    eye = torch.eye(3)
    for s in range(0, len(x), CHUNK):
        chunk = x[s : s + CHUNK][None]
        posed.append(gm.deformer.deform(chunk, subject)[0])  # type: ignore[attr-defined]
        weights = gm.bases(chunk, subject.betas).weights  # type: ignore[attr-defined]
        cols = [gm.deformer.deform_normals(eye[k].expand_as(chunk), weights, subject)[0] for k in range(3)]  # type: ignore[attr-defined]
        rotations.append(torch.stack(cols, dim=-1))  # canonical axis k → column k in the scan's pose
    posed_m = np.asarray(gm.frame.to_metres(torch.cat(posed).double().numpy()))  # type: ignore[attr-defined]
    rot = torch.cat(rotations).double().numpy()
    dist, idx = samples.tree.query(posed_m, k=SCAN_NEIGHBOURS, workers=-1)
    w = 1.0 / np.maximum(dist, 1e-5)
    w /= w.sum(axis=1, keepdims=True)
    scan_rgb = np.einsum("nk,nkc->nc", w, samples.colors[idx].astype(np.float64) / 255.0)
    scan_n = np.einsum("nk,nkc->nc", w, samples.normals[idx].astype(np.float64))
    canonical_n = np.einsum("nij,ni->nj", rot, scan_n)  # Rᵀ n: back into the canonical space
    canonical_n /= np.maximum(np.linalg.norm(canonical_n, axis=1, keepdims=True), 1e-12)
    near = dist[:, 0]
    alpha = np.clip((MAX_DISTANCE_M - near) / BLEND_M, 0.0, 1.0)[:, None]
    alpha_rgb = np.clip((color_distance - near) / BLEND_M, 0.0, 1.0)[:, None]
    colors = alpha_rgb * scan_rgb + (1.0 - alpha_rgb) * np.asarray(model_colors, np.float64)
    normals = alpha * canonical_n + (1.0 - alpha) * np.asarray(model_normals, np.float64)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return colors.astype(np.float32), normals.astype(np.float32), float((alpha_rgb[:, 0] > 0.5).mean())
