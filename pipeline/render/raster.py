"""A vectorised numpy triangle rasteriser with soft studio shading, for headless previews.

Pure functions, numpy in and out, no GPU, no OpenGL. The pipeline per render:

1. project the mesh with a :class:`~pipeline.render.camera.Camera` onto a supersampled grid
   (``ssaa`` x ``ssaa`` samples per output pixel);
2. rasterise all triangles at once, scanline style: every bounding-box row gets a conservative
   column span solved from the edge equations, and only the samples of that span are tested
   exactly (rows and samples go in bounded batches, so memory stays flat for any triangle size).
   Edge functions are exactly antisymmetric on shared edges (each edge is evaluated from its
   endpoints in a canonical order), so a closed mesh has no cracks or speckles whatever the
   vertex order, split (UV-seam) vertices included; samples exactly on an edge go to both faces;
3. resolve visibility with a z-buffer (view depth quantised to 31 bits and packed with the face
   index into one int64 per sample, reduced with ``np.minimum.at``; ties go to the lower face
   index, so output is deterministic);
4. shade the visible samples (deferred): perspective-correct barycentrics interpolate smooth
   vertex normals, vertex colours or per-corner UVs; textures are sampled bilinearly; a key, fill
   and rim light (Lambert, a little Blinn-Phong specular) plus a sky/ground ambient light them;
5. average the samples in linear light and encode sRGB.

Colour convention: every colour going in (vertex colours, textures, ``base_color``, background)
is sRGB-encoded, as albedo textures are; shading happens in linear light.

Frames: see :mod:`pipeline.render.camera` (world = asset frame, pixel origin top-left).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pipeline.geometry.attributes import vertex_normals as geometry_vertex_normals
from pipeline.render.camera import Camera, Vec3, frame_head

ColorLike = tuple[float, float, float] | np.ndarray
#: One sRGB colour (3,) for a flat background, or ``(top, bottom)`` (2, 3) for a vertical gradient.
BackgroundLike = ColorLike | tuple[ColorLike, ColorLike]

#: Default vertical background gradient, sRGB (top, bottom).
DEFAULT_BACKGROUND: tuple[Vec3, Vec3] = ((0.64, 0.65, 0.67), (0.34, 0.35, 0.37))
#: Default albedo when neither vertex colours nor a texture is given: a light clay, sRGB.
CLAY: Vec3 = (0.78, 0.74, 0.70)

_KEY_MAX = np.iinfo(np.int64).max
_DEPTH_LEVELS = (1 << 31) - 2
_CHUNK = 1 << 18  # candidate samples per vectorised batch (bounds peak memory to ~60 MB)
_ROW_CHUNK = 1 << 16  # bounding-box rows per scanline set-up batch
_SHADE_CHUNK = 1 << 18  # fragments shaded per batch


# ----------------------------------------------------------------------------------------------
# colour helpers


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """Decode sRGB to linear light.

    Args:
        values: float array of any shape, sRGB-encoded, nominally in [0, 1].

    Returns:
        float array of the same shape, linear light.
    """
    v = np.asarray(values, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.0) + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(values: np.ndarray) -> np.ndarray:
    """Encode linear light as sRGB, clipping to [0, 1].

    Args:
        values: float array of any shape, linear light.

    Returns:
        float array of the same shape, sRGB-encoded in [0, 1].
    """
    v = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    return np.where(v <= 0.0031308, v * 12.92, 1.055 * v ** (1.0 / 2.4) - 0.055)


_SRGB_U8_TO_LINEAR = srgb_to_linear(np.arange(256) / 255.0).astype(np.float32)


def _colors_to_linear(values: np.ndarray, name: str) -> np.ndarray:
    """uint8 or float sRGB colours (..., C) -> float64 linear (..., C)."""
    arr = np.asarray(values)
    if arr.dtype == np.uint8:
        return _SRGB_U8_TO_LINEAR[arr].astype(np.float64)
    if not np.issubdtype(arr.dtype, np.floating) and not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{name}: expected uint8 or float sRGB values, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or inf")
    return srgb_to_linear(np.clip(arr, 0.0, 1.0))


def _color3(value: object, name: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != (3,):
        raise ValueError(f"{name}: expected an RGB triple, got shape {arr.shape}")
    if arr.dtype == np.uint8:
        return arr.astype(np.float64) / 255.0
    return np.clip(arr.astype(np.float64), 0.0, 1.0)


# ----------------------------------------------------------------------------------------------
# lighting


@dataclass(frozen=True)
class Light:
    """A directional light fixed to the camera, so every view is lit the same way.

    Attributes:
        direction: (3,) direction *towards* the light in the camera frame (+X right, +Y up, +Z
            towards the viewer); normalised on use.
        intensity: linear radiance scale.
        color: linear RGB tint.
    """

    direction: Vec3
    intensity: float
    color: Vec3 = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Lighting:
    """The light rig used to shade a render.

    Attributes:
        lights: directional lights (Lambert diffuse + Blinn-Phong specular each).
        sky: linear RGB ambient from above (camera +Y); blended to ``ground`` by the normal.
        ground: linear RGB ambient from below.
        specular: Blinn-Phong specular strength, relative to each light's intensity.
        shininess: Blinn-Phong exponent.
        exposure: linear multiplier applied before the sRGB encode.
    """

    lights: tuple[Light, ...]
    sky: Vec3 = (0.14, 0.145, 0.155)
    ground: Vec3 = (0.05, 0.047, 0.044)
    specular: float = 0.2
    shininess: float = 40.0
    exposure: float = 1.0


#: Soft three-light studio rig: warm key from the upper left, cool fill from the right, a rim
#: light from behind-above, a sky/ground ambient and a little specular.
STUDIO_LIGHTING = Lighting(
    lights=(
        Light(direction=(-0.60, 0.55, 0.58), intensity=0.95, color=(1.0, 0.96, 0.90)),
        Light(direction=(0.80, 0.00, 0.60), intensity=0.28, color=(0.90, 0.95, 1.0)),
        Light(direction=(0.70, 0.45, -0.55), intensity=0.90, color=(1.0, 1.0, 1.0)),
    ),
    sky=(0.14, 0.145, 0.155),
    ground=(0.05, 0.047, 0.044),
    specular=0.2,
    shininess=40.0,
)


# ----------------------------------------------------------------------------------------------
# geometry helpers


def vertex_normals(points: np.ndarray, faces: np.ndarray, *, weld: bool = True) -> np.ndarray:
    """(V, 3) float64 smooth normals as the renderer shades them: welded at bit-identical positions
    (UV-seam copies shade as one), zeros where no face touches (`pipeline.geometry.attributes`)."""
    return geometry_vertex_normals(points, faces, weld=weld, unused=(0.0, 0.0, 0.0), dtype=np.float64)


# ----------------------------------------------------------------------------------------------
# rasterisation


@dataclass(frozen=True)
class Fragments:
    """Visible surface samples of a rasterised mesh, one per covered sample (compact form).

    Attributes:
        sample: (K,) int64 flat sample index ``row * width + column`` into the raster grid.
        face: (K,) int64 index of the visible face at that sample.
        bary: (K, 3) float64 perspective-correct barycentric weights of the face's corners.
        depth: (K,) float64 view depth (distance along the viewing axis, world units).
        front: (K,) bool, True where the face is front-facing (counter-clockwise as the camera
            sees it).
    """

    sample: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    depth: np.ndarray
    front: np.ndarray


@dataclass(frozen=True)
class Raster:
    """Dense G-buffer of :func:`rasterize`.

    Attributes:
        face_ids: (H, W) int32 visible face per pixel, -1 where nothing was drawn.
        bary: (H, W, 3) float32 perspective-correct barycentrics (zeros where empty).
        depth: (H, W) float32 view depth, +inf where empty.
        front: (H, W) bool, True where the visible face is front-facing.
    """

    face_ids: np.ndarray
    bary: np.ndarray
    depth: np.ndarray
    front: np.ndarray


def _check_mesh(points: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points: expected shape (V, 3), got {pts.shape}")
    pts = pts.astype(np.float64)
    if not np.all(np.isfinite(pts)):
        raise ValueError("points: contain NaN or inf")
    fcs = np.asarray(faces)
    if fcs.size == 0:
        fcs = fcs.reshape(0, 3)
    if fcs.ndim != 2 or fcs.shape[1] != 3:
        raise ValueError(f"faces: expected shape (F, 3), got {fcs.shape}")
    if not np.issubdtype(fcs.dtype, np.integer):
        raise ValueError(f"faces: expected integer indices, got dtype {fcs.dtype}")
    fcs = fcs.astype(np.int64)
    if fcs.size and (fcs.min() < 0 or fcs.max() >= len(pts)):
        raise ValueError(f"faces: indices must be in [0, {len(pts)}), got [{fcs.min()}, {fcs.max()}]")
    if len(fcs) >= 1 << 32:
        raise ValueError("faces: at most 2**32 - 1 faces are supported")
    return pts, fcs


def _check_size(size: tuple[int, int]) -> tuple[int, int]:
    if len(size) != 2 or int(size[0]) < 1 or int(size[1]) < 1:
        raise ValueError(f"size: expected (width, height) of positive ints, got {size!r}")
    return int(size[0]), int(size[1])


def _edge_coefficients(tri_xy: np.ndarray, area2: np.ndarray) -> np.ndarray:
    """Per-face (F, 9) coefficients ``[A0 A1 A2 B0 B1 B2 C0 C1 C2]`` of the edge functions.

    ``E_k(x, y) = A_k x + B_k y + C_k`` is the edge function of the edge opposite corner ``k``,
    signed so that it is >= 0 inside the triangle and equals ``|area2| * bary_k``. Each edge's
    line is computed from its endpoints in a canonical (lexicographic by position) order and only
    then negated as needed, so two faces sharing an edge evaluate bit-identical magnitudes of
    opposite sign: a sample is never rejected by both (no cracks).
    """
    a = tri_xy[:, [1, 2, 0]]  # (F, 3, 2) edge k goes from corner k+1 ...
    b = tri_xy[:, [2, 0, 1]]  # ... to corner k+2
    swap = (a[..., 0] > b[..., 0]) | ((a[..., 0] == b[..., 0]) & (a[..., 1] > b[..., 1]))
    p = np.where(swap[..., None], b, a)
    q = np.where(swap[..., None], a, b)
    dx = q[..., 0] - p[..., 0]
    dy = q[..., 1] - p[..., 1]
    coef_a = -dy
    coef_b = dx
    coef_c = dy * p[..., 0] - dx * p[..., 1]
    # E for the oriented edge a->b is E_canonical * (-1 if swapped); inside means sign(area2).
    sign = np.where(swap, -1.0, 1.0) * np.sign(area2)[:, None]
    return np.concatenate([coef_a * sign, coef_b * sign, coef_c * sign], axis=1)


def _row_terms(coef: np.ndarray, face: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: (3, R) x-coefficients ``A`` and (3, R) ``B * (y + 0.5) + C`` of the edge functions.

    The edge function at sample ``(x, y)`` is then ``A * (x + 0.5) + rowterm``, always evaluated in
    this order, so that neighbouring faces get bit-identical magnitudes on their shared edge.
    """
    c = coef[:, face]  # coef is (9, M), structure of arrays
    sy = y.astype(np.float64) + 0.5
    return c[0:3], c[3:6] * sy + c[6:9]


def _row_spans(
    coef_a: np.ndarray, rowterm: np.ndarray, i0: np.ndarray, i1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Conservative (R,) int64 column range ``[x_lo, x_hi]`` where a row may be inside its face.

    Solves ``A x + rowterm >= 0`` per edge, widens by one sample each side (the exact per-sample
    test decides), and clips to the face's bounding box; empty rows get ``x_hi < x_lo``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -rowterm / coef_a - 0.5  # column index where the edge crosses
    lo = np.where(coef_a > 0.0, bound, -np.inf)
    hi = np.where(coef_a < 0.0, bound, np.inf)
    lo = np.maximum(np.maximum(lo[0], lo[1]), lo[2])
    hi = np.minimum(np.minimum(hi[0], hi[1]), hi[2])
    dead = (coef_a == 0.0) & (rowterm < 0.0)
    dead = dead[0] | dead[1] | dead[2]
    x_lo = np.maximum(np.floor(np.maximum(lo, -1.0)) - 1.0, i0).astype(np.int64)
    x_hi = np.minimum(np.ceil(np.minimum(hi, 1e15)) + 1.0, i1).astype(np.int64)
    return x_lo, np.where(dead, x_lo - 1, x_hi)


def rasterize_fragments(
    points: np.ndarray,
    faces: np.ndarray,
    camera: Camera,
    size: tuple[int, int],
    *,
    cull_backfaces: bool = True,
) -> Fragments:
    """Rasterise a mesh and resolve visibility per pixel (one sample at each pixel centre).

    Args:
        points: (V, 3) float array, world frame (asset frame for assets).
        faces: (F, 3) int array of vertex indices, counter-clockwise seen from outside.
        camera: the camera.
        size: grid ``(width, height)``.
        cull_backfaces: drop faces the camera sees clockwise (from behind); otherwise they are drawn and
            flagged ``front=False``.

    Returns:
        The visible fragments, sorted by sample index.

    Raises:
        ValueError: malformed or non-finite input.
    """
    pts, fcs = _check_mesh(points, faces)
    width, height = _check_size(size)
    xy, depth = camera.project(pts, (width, height))
    empty = Fragments(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool))
    if len(fcs) == 0:
        return empty

    tri_z = depth[fcs]  # (F, 3)
    ok = np.all(tri_z > camera.near, axis=1)
    tri_xy = xy[fcs]  # (F, 3, 2)
    with np.errstate(invalid="ignore"):
        ok &= np.all(np.isfinite(tri_xy), axis=(1, 2))
    tri_xy = np.where(ok[:, None, None], tri_xy, 0.0)
    e1 = tri_xy[:, 1] - tri_xy[:, 0]
    e2 = tri_xy[:, 2] - tri_xy[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # pixel y points down: front faces < 0
    front = area2 < 0.0
    ok &= area2 != 0.0
    if cull_backfaces:
        ok &= front
    # Sample centres (i + 0.5, j + 0.5) inside the face's bounding box, clipped to the grid.
    lo = np.ceil(tri_xy.min(axis=1) - 0.5)
    hi = np.floor(tri_xy.max(axis=1) - 0.5)
    i0 = np.clip(lo[:, 0], 0, width).astype(np.int64)
    j0 = np.clip(lo[:, 1], 0, height).astype(np.int64)
    i1 = np.clip(hi[:, 0], -1, width - 1).astype(np.int64)
    j1 = np.clip(hi[:, 1], -1, height - 1).astype(np.int64)
    ok &= (i1 >= i0) & (j1 >= j0)
    idx = np.flatnonzero(ok)
    if len(idx) == 0:
        return empty

    coef = np.ascontiguousarray(_edge_coefficients(tri_xy[idx], area2[idx]).T)  # (9, M)
    inv_z = np.ascontiguousarray(1.0 / tri_z[idx].T)  # (3, M)
    z_lo = float(tri_z[idx].min())
    z_hi = float(tri_z[idx].max())
    z_scale = _DEPTH_LEVELS / (z_hi - z_lo) if z_hi > z_lo else 0.0
    i0, i1, j0 = i0[idx], i1[idx], j0[idx]
    bh = j1[idx] - j0 + 1

    zbuf = np.full(width * height, _KEY_MAX, dtype=np.int64)
    row_end = np.cumsum(bh)
    cuts = np.searchsorted(row_end, np.arange(0, int(row_end[-1]), _ROW_CHUNK), side="right")
    cuts = np.unique(np.concatenate([[0], cuts, [len(idx)]]))
    for f0, f1 in zip(cuts[:-1], cuts[1:], strict=True):
        # Scanline set-up, vectorised over every bounding-box row of this batch of faces.
        n_rows = bh[f0:f1]
        face = np.repeat(np.arange(f0, f1), n_rows)
        y = np.arange(len(face)) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows) + j0[face]
        coef_a, rowterm = _row_terms(coef, face, y)
        x_lo, x_hi = _row_spans(coef_a, rowterm, i0[face], i1[face])
        live = np.flatnonzero(x_hi >= x_lo)
        if len(live) == 0:
            continue
        face, y, coef_a, rowterm = face[live], y[live], coef_a[:, live], rowterm[:, live]
        x_lo, span = x_lo[live], x_hi[live] - x_lo[live] + 1
        span_end = np.cumsum(span)
        sub = np.searchsorted(span_end, np.arange(0, int(span_end[-1]), _CHUNK), side="right")
        sub = np.unique(np.concatenate([[0], sub, [len(face)]]))
        for r0, r1 in zip(sub[:-1], sub[1:], strict=True):
            # Exact edge tests on the candidate samples of each row span.
            n = span[r0:r1]
            row = np.repeat(np.arange(r0, r1), n)
            offset = (x_lo[r0:r1] - (span_end[r0:r1] - n - (span_end[r0 - 1] if r0 else 0))) + 0.5
            sx = np.arange(int(n.sum()), dtype=np.float64) + offset[row - r0]
            edge = coef_a[:, row] * sx + rowterm[:, row]  # (3, N)
            inside = np.flatnonzero(np.minimum(np.minimum(edge[0], edge[1]), edge[2]) >= 0.0)
            if len(inside) == 0:
                continue
            edge, row, sx = edge[:, inside], row[inside], sx[inside]
            f = face[row]
            w = edge * inv_z[:, f]
            z = (edge[0] + edge[1] + edge[2]) / (w[0] + w[1] + w[2])
            q = np.clip((z - z_lo) * z_scale, 0, _DEPTH_LEVELS).astype(np.int64)
            sample = y[row] * width + sx.astype(np.int64)
            np.minimum.at(zbuf, sample, (q << 32) | idx[f])

    sample = np.flatnonzero(zbuf != _KEY_MAX)
    face_global = zbuf[sample] & 0xFFFFFFFF
    # Re-evaluate the winners with the same formula (deferred shading needs only their weights).
    local = np.searchsorted(idx, face_global)
    bary = np.empty((len(sample), 3))
    z = np.empty(len(sample))
    for k0 in range(0, len(sample), _CHUNK):
        part = slice(k0, k0 + _CHUNK)
        coef_a, rowterm = _row_terms(coef, local[part], sample[part] // width)
        sx = (sample[part] % width).astype(np.float64) + 0.5
        edge = np.maximum(coef_a * sx + rowterm, 0.0)  # (3, k)
        w = edge * inv_z[:, local[part]]
        w_sum = w[0] + w[1] + w[2]
        bary[part] = (w / w_sum).T
        z[part] = (edge[0] + edge[1] + edge[2]) / w_sum
    return Fragments(sample, face_global, bary, z, front[face_global])


def rasterize(
    points: np.ndarray,
    faces: np.ndarray,
    camera: Camera,
    size: tuple[int, int],
    *,
    cull_backfaces: bool = True,
) -> Raster:
    """Rasterise a mesh into a dense G-buffer (one sample at each pixel centre).

    Args:
        points: (V, 3) float array, world frame (asset frame for assets).
        faces: (F, 3) int array of vertex indices, counter-clockwise seen from outside.
        camera: the camera.
        size: image ``(width, height)``.
        cull_backfaces: drop faces the camera sees clockwise (from behind).

    Returns:
        The G-buffer; arrays are (H, W, ...).
    """
    width, height = _check_size(size)
    frags = rasterize_fragments(points, faces, camera, (width, height), cull_backfaces=cull_backfaces)
    face_ids = np.full(width * height, -1, dtype=np.int32)
    bary = np.zeros((width * height, 3), dtype=np.float32)
    depth = np.full(width * height, np.inf, dtype=np.float32)
    front = np.zeros(width * height, dtype=bool)
    face_ids[frags.sample] = frags.face
    bary[frags.sample] = frags.bary
    depth[frags.sample] = frags.depth
    front[frags.sample] = frags.front
    return Raster(
        face_ids.reshape(height, width),
        bary.reshape(height, width, 3),
        depth.reshape(height, width),
        front.reshape(height, width),
    )


# ----------------------------------------------------------------------------------------------
# shading


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup with clamp-to-edge, returning linear light.

    Args:
        texture: (Ht, Wt, C) or (Ht, Wt) uint8 or float [0, 1] sRGB image, row 0 at the top.
            Only the first three channels are used (alpha is ignored); one channel is grey.
        uv: (K, 2) float texture coordinates, origin bottom-left (USD/OpenGL): u to the right,
            v up; texel centres at ``((i + 0.5) / Wt, 1 - (j + 0.5) / Ht)``.

    Returns:
        (K, 3) float64 linear RGB.
    """
    tex = np.asarray(texture)
    if tex.ndim == 2:
        tex = tex[:, :, None]
    if tex.ndim != 3 or tex.shape[2] < 1 or tex.shape[0] < 1 or tex.shape[1] < 1:
        raise ValueError(f"texture: expected shape (H, W, C) or (H, W), got {np.shape(texture)}")
    tex = tex[:, :, :3] if tex.shape[2] >= 3 else tex[:, :, :1]
    h, w = tex.shape[:2]
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    uv = np.where(np.isfinite(uv), uv, 0.0)
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    xa, xb = np.clip(x0, 0, w - 1), np.clip(x0 + 1, 0, w - 1)
    ya, yb = np.clip(y0, 0, h - 1), np.clip(y0 + 1, 0, h - 1)

    def texel(yy: np.ndarray, xx: np.ndarray) -> np.ndarray:
        return _colors_to_linear(tex[yy, xx], "texture")

    top = texel(ya, xa) * (1.0 - fx) + texel(ya, xb) * fx
    bottom = texel(yb, xa) * (1.0 - fx) + texel(yb, xb) * fx
    out = top * (1.0 - fy) + bottom * fy
    if out.shape[1] == 1:
        out = np.repeat(out, 3, axis=1)
    return out


def background_image(size: tuple[int, int], background: BackgroundLike = DEFAULT_BACKGROUND) -> np.ndarray:
    """The background in linear light.

    Args:
        size: ``(width, height)``.
        background: one sRGB colour (3,) for a flat background, or a (2, 3) pair ``(top, bottom)``
            for a vertical gradient (interpolated in sRGB); floats in [0, 1] or uint8.

    Returns:
        (H, W, 3) float64 linear RGB.
    """
    width, height = _check_size(size)
    bg = np.asarray(background)
    if bg.shape == (3,):
        top = bottom = _color3(bg, "background")
    elif bg.shape == (2, 3):
        top, bottom = _color3(bg[0], "background"), _color3(bg[1], "background")
    else:
        raise ValueError(f"background: expected an RGB triple or a (top, bottom) pair, got shape {bg.shape}")
    t = ((np.arange(height) + 0.5) / height)[:, None]
    rows = srgb_to_linear(top[None, :] * (1.0 - t) + bottom[None, :] * t)  # (H, 3)
    return np.broadcast_to(rows[:, None, :], (height, width, 3)).copy()


def _check_per_vertex(values: np.ndarray | None, n: int, name: str, cols: tuple[int, ...]) -> None:
    if values is None:
        return
    shape = np.shape(values)
    if len(shape) != 2 or shape[0] != n or shape[1] not in cols:
        want = " or ".join(f"({n}, {c})" for c in cols)
        raise ValueError(f"{name}: expected shape {want}, got {shape}")


def render_mesh(
    points: np.ndarray,
    faces: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    vertex_colors: np.ndarray | None = None,
    uvs: np.ndarray | None = None,
    uv_faces: np.ndarray | None = None,
    texture: np.ndarray | None = None,
    camera: Camera | None = None,
    size: tuple[int, int] = (256, 256),
    ssaa: int = 2,
    background: BackgroundLike = DEFAULT_BACKGROUND,
    base_color: ColorLike = CLAY,
    lighting: Lighting = STUDIO_LIGHTING,
    backfaces: Literal["cull", "shade"] = "shade",
) -> np.ndarray:
    """Render a triangle mesh to an sRGB image on the CPU.

    Args:
        points: (V, 3) float array, world frame (for assets: the asset frame, metres, Y up, face
            towards +Z).
        faces: (F, 3) int array of vertex indices, counter-clockwise seen from outside.
        normals: (V, 3) float vertex normals in the world frame (need not be unit); computed
            (smooth, area-weighted, welded across split vertices) when None.
        vertex_colors: (V, 3) or (V, 4) sRGB vertex colours, float in [0, 1] or uint8; alpha is
            ignored. Mutually exclusive with ``texture``.
        uvs: texture coordinates, origin bottom-left (USD/OpenGL): (T, 2) float indexed by
            ``uv_faces``, or (V, 2) per vertex when ``uv_faces`` is None. Required with ``texture``.
        uv_faces: (F, 3) int indices into ``uvs`` per face corner (faceVarying UVs), or None.
        texture: (Ht, Wt, 3|4) or (Ht, Wt) sRGB albedo, uint8 or float in [0, 1], row 0 at the
            top; sampled bilinearly with clamp-to-edge.
        camera: the camera; None frames the mesh with :func:`~pipeline.render.camera.frame_head`
            from its default three-quarter view.
        size: output ``(width, height)`` in pixels.
        ssaa: supersampling factor per axis (``ssaa**2`` samples per pixel, box filtered).
        background: one sRGB colour (3,) or a vertical gradient ``(top, bottom)`` (2, 3).
        base_color: (3,) sRGB albedo used when neither vertex colours nor a texture is given.
        lighting: the light rig (lights are fixed to the camera).
        backfaces: ``"cull"`` drops faces seen from behind (closed meshes; about 1.5x faster);
            ``"shade"`` draws them two-sided with the normal flipped towards the viewer, so the
            inside of an open mesh (neck opening, mouth) looks solid.

    Returns:
        (H, W, 3) uint8 sRGB image.

    Raises:
        ValueError: malformed, inconsistent or non-finite input.
    """
    pts, fcs = _check_mesh(points, faces)
    width, height = _check_size(size)
    if not isinstance(ssaa, int | np.integer) or not 1 <= int(ssaa) <= 8:
        raise ValueError(f"ssaa: expected an int in [1, 8], got {ssaa!r}")
    if backfaces not in ("cull", "shade"):
        raise ValueError(f"backfaces: expected 'cull' or 'shade', got {backfaces!r}")
    if vertex_colors is not None and texture is not None:
        raise ValueError("vertex_colors and texture are mutually exclusive")
    _check_per_vertex(normals, len(pts), "normals", (3,))
    _check_per_vertex(vertex_colors, len(pts), "vertex_colors", (3, 4))
    if texture is not None:
        if uvs is None:
            raise ValueError("texture: needs uvs")
        uv_arr = np.asarray(uvs, dtype=np.float64)
        if uv_arr.ndim != 2 or uv_arr.shape[1] != 2:
            raise ValueError(f"uvs: expected shape (T, 2), got {uv_arr.shape}")
        if uv_faces is None:
            if len(uv_arr) != len(pts):
                raise ValueError(f"uvs: without uv_faces expected shape ({len(pts)}, 2), got {uv_arr.shape}")
            uv_idx = fcs
        else:
            uv_idx = np.asarray(uv_faces)
            if uv_idx.shape != fcs.shape or not np.issubdtype(uv_idx.dtype, np.integer):
                raise ValueError(f"uv_faces: expected an int array of shape {fcs.shape}, got {uv_idx.shape}")
            if uv_idx.size and (uv_idx.min() < 0 or uv_idx.max() >= len(uv_arr)):
                raise ValueError(f"uv_faces: indices must be in [0, {len(uv_arr)})")
    if camera is None:
        camera = frame_head(pts if len(pts) else np.zeros((1, 3)), aspect=width / height)
    s = int(ssaa)
    grid = (width * s, height * s)

    image = background_image(grid, background).astype(np.float32).reshape(-1, 3)
    frags = rasterize_fragments(pts, fcs, camera, grid, cull_backfaces=backfaces == "cull")
    if len(frags.sample):
        shader = _Shader(pts, fcs, camera, normals, vertex_colors, uvs, uv_faces, texture, base_color, lighting)
        for k0 in range(0, len(frags.sample), _SHADE_CHUNK):
            part = slice(k0, k0 + _SHADE_CHUNK)
            image[frags.sample[part]] = shader(frags.face[part], frags.bary[part], frags.front[part]).T
    image = image.reshape(height, s, width, s, 3).mean(axis=(1, 3), dtype=np.float64) * lighting.exposure
    return np.round(linear_to_srgb(image) * 255.0).astype(np.uint8)


class _Shader:
    """Per-fragment shading; the per-vertex tables are prepared once per render.

    Everything is structure-of-arrays float32 in the camera frame: tables are (C, V), fragment
    attributes (C, K), which keeps numpy's gathers and arithmetic on contiguous rows.
    """

    def __init__(
        self,
        pts: np.ndarray,
        fcs: np.ndarray,
        camera: Camera,
        normals: np.ndarray | None,
        vertex_colors: np.ndarray | None,
        uvs: np.ndarray | None,
        uv_faces: np.ndarray | None,
        texture: np.ndarray | None,
        base_color: ColorLike,
        lighting: Lighting,
    ) -> None:
        rot = camera.rotation()
        self.pts, self.fcs, self.rot = pts, fcs, rot
        self.corners = np.ascontiguousarray(fcs.T)  # (3, F)
        vn = vertex_normals(pts, fcs) if normals is None else np.asarray(normals, dtype=np.float64)
        self.normals = np.ascontiguousarray((vn @ rot.T).T, dtype=np.float32)  # (3, V)
        self.positions = np.ascontiguousarray(((pts - np.asarray(camera.eye)) @ rot.T).T, dtype=np.float32)
        self.colors = None
        self.texture = None
        self.albedo = None
        if vertex_colors is not None:
            vc = _colors_to_linear(np.asarray(vertex_colors)[:, :3], "vertex_colors")
            self.colors = np.ascontiguousarray(vc.T, dtype=np.float32)
        elif texture is not None:
            self.texture = texture
            self.uvs = np.ascontiguousarray(np.asarray(uvs, dtype=np.float64).T)  # (2, T)
            uv_idx = fcs if uv_faces is None else np.asarray(uv_faces, dtype=np.int64)
            self.uv_corners = np.ascontiguousarray(uv_idx.T)  # (3, F)
        else:
            self.albedo = srgb_to_linear(_color3(base_color, "base_color")).astype(np.float32)[:, None]
        self.lighting = lighting
        self.lights = []
        for light in lighting.lights:
            ldir = np.asarray(light.direction, dtype=np.float64)
            ldir = ldir / np.linalg.norm(ldir)
            radiance = light.intensity * np.asarray(light.color, dtype=np.float64)
            self.lights.append((ldir.astype(np.float32), radiance.astype(np.float32)[:, None]))

    @staticmethod
    def _interp(table: np.ndarray, corners: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """(C, V) table at (3, K) corner indices with (3, K) weights -> (C, K)."""
        out = np.take(table, corners[0], axis=1) * bary[0]
        out += np.take(table, corners[1], axis=1) * bary[1]
        out += np.take(table, corners[2], axis=1) * bary[2]
        return out

    @staticmethod
    def _normalize(v: np.ndarray) -> np.ndarray:
        length = np.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        return v / np.maximum(length, np.float32(1e-30))

    def __call__(self, face: np.ndarray, bary64: np.ndarray, front: np.ndarray) -> np.ndarray:
        """(3, K) float32 linear RGB for fragments given as (K,) faces, (K, 3) weights, (K,) flags."""
        corners = np.take(self.corners, face, axis=1)  # (3, K)
        bary = np.ascontiguousarray(bary64.T, dtype=np.float32)
        n = self._interp(self.normals, corners, bary)
        weak = np.flatnonzero(n[0] * n[0] + n[1] * n[1] + n[2] * n[2] < 1e-12)
        if len(weak):  # the smooth normal vanishes (isolated or opposing normals): use the face's
            tri = self.pts[self.fcs[face[weak]]]
            n[:, weak] = (np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) @ self.rot.T).T
        n = np.where(front, n, -n)  # two-sided: back faces are lit as seen from the viewer's side
        n = self._normalize(n)
        view = -self._normalize(self._interp(self.positions, corners, bary))

        if self.colors is not None:
            albedo = self._interp(self.colors, corners, bary)
        elif self.texture is not None:
            uv_corners = np.take(self.uv_corners, face, axis=1)
            uv = self._interp(self.uvs, uv_corners, bary64.T)
            albedo = sample_texture(self.texture, uv.T).T.astype(np.float32)
        else:
            albedo = self.albedo

        lighting = self.lighting
        sky = np.asarray(lighting.sky, dtype=np.float32)[:, None]
        ground = np.asarray(lighting.ground, dtype=np.float32)[:, None]
        diffuse = ground + (sky - ground) * (0.5 + 0.5 * n[1])
        specular = np.zeros_like(n)
        shininess = np.float32(lighting.shininess)
        for ldir, radiance in self.lights:
            ndl = np.maximum(n[0] * ldir[0] + n[1] * ldir[1] + n[2] * ldir[2], 0.0)
            diffuse += ndl * radiance
            if lighting.specular > 0.0:
                half = self._normalize(view + ldir[:, None])
                ndh = np.maximum(n[0] * half[0] + n[1] * half[1] + n[2] * half[2], 0.0)
                spec = np.where(ndl > 0.0, ndh**shininess, 0.0) * np.float32(lighting.specular)
                specular += spec * radiance
        return albedo * diffuse + specular
