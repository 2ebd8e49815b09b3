"""The head model's own canonical surface as a prior of G, and its UV atlas as a colour path.

Frames: every point is in the model frame (`pipeline.model.deformer.ModelFrame`) and in the
**neutral** canonical space, where G, N, T and C live: there the face of every subject lies on
the β = 0 template in the canonical pose (jaw open 0.2 rad, ψ = 0) once D has removed β.

- **Occupancy prior.** A grid of the template's signed distance (the skin closed at its openings,
  union the two eyeballs, as the synthetic scans are built) is stored with the weights. G's
  logit becomes ``prior(x) + residual(x)`` with ``prior = clamp(−sdf / τ, −L, L)``; with the
  residual's last layer zero at start, the model starts as the bare template head and its
  capacity goes to hair, neck, shoulders and identity. Trilinear reads of the grid are
  differentiable in x (``grid_sample``), so Broyden's implicit gradients see the prior.
- **UV colour path.** The template's UV atlas carries a linear texture model (mean + K whitened
  components, fitted by PCA to the training scans' colours unwrapped into that atlas, see
  `fit_uv_texture_model`). A point's texture coordinate is that of its closest template point.

The grid is built once per training run (`build_prior_grid`, a few seconds) and saved in the
checkpoint; a freshly constructed, unbuilt prior is all zeros (no prior).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.geometry.topology import close_boundary_loops
from pipeline.model.head_model import HeadModel

PRIOR_TAU_M = 0.001  # metres per logit unit of the prior
PRIOR_CLAMP = 6.0  # |prior logit| ≤ this: the prior acts within ±6 mm of the template
GRID_VOXEL_M = 0.002  # prior grid spacing, metres
GRID_MARGIN_M = 0.03  # grid extends this far beyond the template's bounding box
COARSE_FACTOR = 4  # exact distances only where a 4× coarser pass says the surface is near


def skin_faces(model: HeadModel) -> np.ndarray:
    """(F', 3) int64 faces whose vertices are all skin (part 0), or all faces without part labels."""
    if model.part_ids is None:
        return model.faces.astype(np.int64)
    return model.faces[model.part_ids[model.faces].max(axis=1) == 0].astype(np.int64)


def eye_radii(model: HeadModel, vertices: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(2,) eyeball radii: mean distance of each eye's vertices to its joint (0 without eye parts)."""
    out = []
    for side, name in enumerate(("left_eye", "right_eye")):
        if model.part_ids is None or name not in model.part_names:
            out.append(0.0)
            continue
        idx = np.nonzero(model.part_ids == model.part_names.index(name))[0]
        out.append(float(np.linalg.norm(vertices[idx] - joints[3 + side], axis=1).mean()))
    return np.asarray(out)


_TREES: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, Any]] = {}


def _template_tree(vertices: np.ndarray, faces: np.ndarray) -> Any:
    """libigl's bounding-box tree of a template mesh, built once (queries come in many blocks).

    Kept outside `TemplateSurface` so the surface stays plain data (copied and pickled with the
    model); the cache holds the arrays it is keyed by, so their ids are not reused.
    """
    key = (id(vertices), id(faces))
    if key not in _TREES:
        import igl

        tree = igl.AABB()
        tree.init(vertices, faces)
        if len(_TREES) >= 4:
            _TREES.pop(next(iter(_TREES)))
        _TREES[key] = (vertices, faces, tree)
    return _TREES[key][2]


@dataclass(frozen=True)
class TemplateSurface:
    """The canonical β = 0 template in the model frame.

    Attributes:
        vertices: (V, 3) float64 template vertices in the canonical pose, model frame.
        faces: (F, 3) int64 all faces (skin and eyes).
        closed_vertices, closed_faces: the skin alone, its openings closed by fans.
        eye_centres: (2, 3) float64 the eye joints, model frame.
        eye_radii: (2,) float64 eyeball radii, model units.
    """

    vertices: np.ndarray
    faces: np.ndarray
    closed_vertices: np.ndarray
    closed_faces: np.ndarray
    eye_centres: np.ndarray
    eye_radii: np.ndarray

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) float64 signed distance (negative inside), model units, at (N, 3) model-frame points."""
        import igl

        p = np.ascontiguousarray(points, np.float64)
        tree = igl.AABB()
        tree.init(self.closed_vertices, self.closed_faces)
        sq, _, _ = tree.squared_distance(self.closed_vertices, self.closed_faces, p)
        inside = igl.fast_winding_number(self.closed_vertices, self.closed_faces, p) > 0.5
        skin = np.sqrt(np.maximum(sq, 0.0)) * np.where(inside, -1.0, 1.0)
        eyes = [
            np.linalg.norm(p - c, axis=1) - r for c, r in zip(self.eye_centres, self.eye_radii, strict=True) if r > 0
        ]
        return np.minimum(skin, np.min(eyes, axis=0)) if eyes else skin

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest template point of (N, 3) model-frame points: (distance (N,), face (N,), bary (N, 3))."""
        import igl

        p = np.ascontiguousarray(points, np.float64)
        sq, face, close = _template_tree(self.vertices, self.faces).squared_distance(self.vertices, self.faces, p)
        face = np.asarray(face, np.int64)
        tri = self.vertices[self.faces[face]]
        bary = igl.barycentric_coordinates(
            np.ascontiguousarray(close, np.float64), *(np.ascontiguousarray(tri[:, k]) for k in range(3))
        )
        return np.sqrt(np.maximum(sq, 0.0)), face, np.clip(np.asarray(bary, np.float64), 0.0, 1.0)


UV_ATLAS_PADDING = 2  # texels between charts of the face atlas


@dataclass(frozen=True)
class FaceAtlas:
    """A UV atlas of the head model's face region and eyes only (all texels go to what shows).

    Attributes:
        uvs: (T, 2) float32 in [0, 1], origin bottom-left.
        uv_faces: (F, 3) int64 per head-model face, -1 rows for faces outside the region.
        size: texture size it is packed for.
        digest: sha256 of the arrays (prepared caches record it; training checks it).
    """

    uvs: np.ndarray
    uv_faces: np.ndarray
    size: int
    digest: str


def face_atlas(model: HeadModel, size: int) -> FaceAtlas:
    """Chart the face-mask and eyeball faces of the rest template (xatlas) for a ``size``² texture.

    Without a face mask every face is charted.
    """
    import hashlib

    from pipeline.geometry.uv import unwrap

    faces = model.faces.astype(np.int64)
    keep = np.ones(len(faces), bool)
    if model.face_mask is not None:
        region = model.face_mask.astype(bool).copy()
        if model.part_ids is not None:
            region |= model.part_ids > 0
        keep = region[faces].all(axis=1)
    sel = np.nonzero(keep)[0]
    layout = unwrap(model.v_template.astype(np.float64), faces[sel], size=size, padding=UV_ATLAS_PADDING,
                    max_chart_fraction=None)  # fmt: skip
    uv_faces = np.full((len(faces), 3), -1, np.int64)
    uv_faces[sel] = layout.uv_faces
    uvs = layout.uvs.astype(np.float32)
    digest = hashlib.sha256(uvs.tobytes() + uv_faces.tobytes()).hexdigest()
    return FaceAtlas(uvs=uvs, uv_faces=uv_faces, size=int(size), digest=digest)


def template_surface(model: HeadModel, canonical_vertices: np.ndarray, canonical_joints: np.ndarray) -> TemplateSurface:
    """The `TemplateSurface` of a head model posed canonically (model-frame arrays from `FlameLayer`)."""
    v = np.asarray(canonical_vertices, np.float64)
    closed_v, closed_f = close_boundary_loops(v, skin_faces(model))
    j = np.asarray(canonical_joints, np.float64)
    return TemplateSurface(
        vertices=v,
        faces=model.faces.astype(np.int64),
        closed_vertices=np.ascontiguousarray(closed_v),
        closed_faces=np.ascontiguousarray(closed_f, np.int64),
        eye_centres=j[3:5].copy(),
        eye_radii=eye_radii(model, v, j),
    )


def grid_geometry(surface_vertices: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Bounds (lo, hi) and (D, H, W) of the prior grid around the template (model frame)."""
    voxel = GRID_VOXEL_M * scale
    lo = surface_vertices.min(axis=0) - GRID_MARGIN_M * scale
    hi = surface_vertices.max(axis=0) + GRID_MARGIN_M * scale
    counts = np.ceil((hi - lo) / voxel).astype(int) + 1
    hi = lo + (counts - 1) * voxel
    return lo, hi, (int(counts[2]), int(counts[1]), int(counts[0]))


def build_prior_grid(surface: TemplateSurface, scale: float) -> torch.Tensor:
    """(D, H, W) float32 clamped prior logits ``clamp(−sdf / τ, ±L)`` on the `grid_geometry` lattice.

    Distances are exact (libigl) near the surface and taken from a 4× coarser pass elsewhere,
    where they only decide the sign of a clamped value.
    """
    lo, hi, (nd, nh, nw) = grid_geometry(surface.vertices, scale)
    tau = PRIOR_TAU_M * scale
    axes = [np.linspace(lo[k], hi[k], n) for k, n in zip(range(3), (nw, nh, nd), strict=True)]
    coarse_axes = [
        a[::COARSE_FACTOR] if a[::COARSE_FACTOR][-1] == a[-1] else np.append(a[::COARSE_FACTOR], a[-1]) for a in axes
    ]
    cx, cy, cz = np.meshgrid(*coarse_axes, indexing="ij")
    coarse = surface.signed_distance(np.stack([cx, cy, cz], axis=-1).reshape(-1, 3)).reshape(cx.shape)
    from scipy.interpolate import RegularGridInterpolator

    interp = RegularGridInterpolator(coarse_axes, coarse)
    fx, fy, fz = np.meshgrid(*axes, indexing="ij")
    fine_pts = np.stack([fx, fy, fz], axis=-1).reshape(-1, 3)
    sdf = interp(fine_pts)
    coarse_voxel = COARSE_FACTOR * GRID_VOXEL_M * scale
    near = np.abs(sdf) < PRIOR_CLAMP * tau + 2.0 * math.sqrt(3.0) * coarse_voxel
    sdf[near] = surface.signed_distance(fine_pts[near])
    logit = np.clip(-sdf / tau, -PRIOR_CLAMP, PRIOR_CLAMP).reshape(nw, nh, nd)
    return torch.from_numpy(np.ascontiguousarray(np.transpose(logit, (2, 1, 0)), dtype=np.float32))


class TemplatePrior(nn.Module):
    """G's occupancy prior and T's UV colour path (see the module docstring).

    Buffers (saved in checkpoints): ``grid`` (D, H, W) prior logits, ``lo``/``hi`` (3,) its
    model-frame bounds, ``built`` () 1 once filled; ``uv_mean`` (3, R, R) and ``uv_basis``
    (K, 3, R, R) the texture model in [0, 1] RGB, ``uv_coverage`` (1, R, R) the fraction of
    training scans that showed each texel.

    Args:
        surface: the canonical template.
        scale: metres → model units of the frame.
        uv_components: K, 0 for no colour path.
        uv_size: R.
    """

    def __init__(
        self, surface: TemplateSurface, scale: float, atlas: FaceAtlas | None = None, uv_components: int = 0
    ) -> None:
        super().__init__()
        self.surface = surface
        self.scale = float(scale)
        lo, hi, shape = grid_geometry(surface.vertices, scale)
        self.register_buffer("grid", torch.zeros(shape, dtype=torch.float16))
        self.register_buffer("lo", torch.tensor(lo, dtype=torch.float32))
        self.register_buffer("hi", torch.tensor(hi, dtype=torch.float32))
        self.register_buffer("built", torch.zeros(()))
        self.uv_components = int(uv_components) if atlas is not None else 0
        if self.uv_components:
            assert atlas is not None
            r = atlas.size
            self.register_buffer("atlas_uvs", torch.from_numpy(atlas.uvs.copy()))
            self.register_buffer("atlas_uv_faces", torch.from_numpy(atlas.uv_faces.copy()))
            self.register_buffer("uv_mean", torch.full((3, r, r), 0.5))
            self.register_buffer("uv_basis", torch.zeros(self.uv_components, 3, r, r, dtype=torch.float16))
            self.register_buffer("uv_coverage", torch.zeros(1, r, r))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003
        # the saved atlas is the one the texture model was fitted in: take its size, whatever this
        # machine's xatlas would chart
        for name in ("atlas_uvs", "atlas_uv_faces"):
            key = prefix + name
            if key in state_dict and hasattr(self, name) and getattr(self, name).shape != state_dict[key].shape:
                setattr(self, name, torch.empty_like(state_dict[key]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def build_(self) -> None:
        """Fill ``grid`` from the template (once per training run)."""
        self.grid.copy_(build_prior_grid(self.surface, self.scale).to(self.grid.dtype))
        self.built.fill_(1.0)

    def logit(self, x_n: torch.Tensor) -> torch.Tensor:
        """(..., 3) neutral points → (...) prior logit (positive inside), differentiable in x."""
        lead = x_n.shape[:-1]
        norm = (x_n.reshape(1, -1, 1, 1, 3) - self.lo) / (self.hi - self.lo) * 2.0 - 1.0
        grid = self.grid.float()[None, None]
        out = F.grid_sample(grid, norm.float(), mode="bilinear", padding_mode="border", align_corners=True)
        return out.reshape(lead).to(x_n.dtype)

    @torch.no_grad()
    def uv_lookup(self, x_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(..., 3) neutral points → (atlas coordinates (..., 2), distance to the template (...) model units).

        Points whose closest template face is outside the face atlas get an infinite distance.
        """
        flat = x_n.detach().reshape(-1, 3).cpu().numpy().astype(np.float64)
        dist, face, bary = self.surface.closest(flat)
        uv_faces = self.atlas_uv_faces.numpy()[face]
        outside = uv_faces[:, 0] < 0
        uv = np.einsum("nk,nkc->nc", bary, self.atlas_uvs.numpy()[np.maximum(uv_faces, 0)].astype(np.float64))
        dist = np.where(outside, np.inf, dist)
        lead = x_n.shape[:-1]
        return (
            torch.from_numpy(uv).to(x_n).reshape(*lead, 2),
            torch.from_numpy(dist).to(x_n).reshape(lead),
        )

    def texture(self, coefficients: torch.Tensor) -> torch.Tensor:
        """(B, K) whitened coefficients → (B, 3, R, R) RGB texture in [0, 1] (not clamped)."""
        return self.uv_mean[None] + torch.einsum("bk,kcij->bcij", coefficients, self.uv_basis.float())

    def sample_texture(self, texture: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """Bilinear reads of (B, C, R, R) textures at (B, N, 2) UVs (v up) → (B, N, C)."""
        grid = torch.stack([uv[..., 0] * 2.0 - 1.0, 1.0 - uv[..., 1] * 2.0], dim=-1)[:, :, None, :]
        out = F.grid_sample(
            texture, grid.to(texture.dtype), mode="bilinear", padding_mode="border", align_corners=False
        )
        return out[..., 0].transpose(1, 2)
