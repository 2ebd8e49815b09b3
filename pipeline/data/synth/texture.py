"""Colours of a synthetic scan: skin, lips, brows, stubble, freckles, eyes, hair and clothing.

Colours are a function of *where a surface point belongs*: each point of the scan surface is
classified by the bust's component distances (head skin, eyes, body, hair; soft weights near the
seams), and each component is coloured in its own frame so the pattern sticks to the anatomy:

- head skin: the closest point on the posed skin mesh gives a face and barycentric weights, which
  map the point back to **template space** (the β = 0 rest template), where lips, brows, stubble,
  freckles and cheek redness are defined from the model's landmarks;
- eyes: the direction from the eyeball centre in the eye joint's rest frame (gaze is +Z) gives
  iris, pupil and sclera;
- hair: streak noise in spherical coordinates around the cranium (strands radiate from the crown)
  in the head's rest frame;
- body: skin or a top with a neckline, in the root joint's frame.

All colours are sRGB floats in [0, 1]. `bake_texture` evaluates the same function at the texels
of an xatlas UV atlas (`pipeline.geometry.uv.unwrap`) to get a PNG texture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.asset import AVATAR_PARTS
from pipeline.data.synth.hair import HairSDF, smoothstep
from pipeline.data.synth.noise import ValueNoise
from pipeline.data.synth.params import LookParams
from pipeline.data.synth.sdf import BustSDF, MeshSDF
from pipeline.geometry.defaults import BAKE_PADDING
from pipeline.model.head_model import HeadModel

SCLERA = np.array([0.9, 0.87, 0.84], np.float32)
EYE_LABEL_DISTANCE = 0.0015  # metres: skin this close to an eyeball is labelled eye (the lid opening's cap)
PART_NAMES = AVATAR_PARTS
PUPIL = np.array([0.03, 0.03, 0.035], np.float32)
MOUTH = np.array([0.32, 0.12, 0.12], np.float32)
IRIS_ANGLE, PUPIL_ANGLE = 0.42, 0.16  # radians from the gaze axis on a ~15.5 mm eyeball


def barycentric(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(N, 3) barycentric weights of (N, 3) points in triangles with corners (N, 3) a, b, c.

    Points off the plane are projected; degenerate triangles give (1, 0, 0).
    """
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = np.abs(den) > 1e-20
    den = np.where(ok, den, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / den, 0.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / den, 0.0)
    return np.clip(np.stack([1.0 - v - w, v, w], axis=1), 0.0, 1.0)


def _mix(base: np.ndarray, colour: np.ndarray, amount: np.ndarray) -> np.ndarray:
    amount = np.clip(amount, 0.0, 1.0)[:, None]
    return base * (1.0 - amount) + np.asarray(colour) * amount


def _gauss(points: np.ndarray, centre: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    return np.exp(-0.5 * np.sum(((points - centre) / sigma) ** 2, axis=1))


class SkinPattern:
    """Skin colour as a function of template-space position (β = 0 rest template, metres).

    Args:
        model: the head model (its template and landmarks; features whose landmarks are
            missing are left out).
        look: the identity's colours.
    """

    def __init__(self, model: HeadModel, look: LookParams) -> None:
        self.look = look
        self.noise = ValueNoise(look.seed)
        v = model.v_template.astype(np.float64)
        lm = {k: v[i] for k, i in model.landmarks.items()}
        self.lm = lm
        j = model.j_regressor.astype(np.float64) @ v
        self.eye_centres = j[3:5]
        self.eye_y = float(j[3:5, 1].mean())
        self.eye_z = float(j[3:5, 2].mean())

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) float32 sRGB colours at (N, 3) template-space points."""
        look, lm, noise = self.look, self.lm, self.noise
        base = np.asarray(look.skin, np.float64)
        mottle = noise.fbm(x, 28.0, octaves=3)
        col = base[None] * (1.0 + look.skin_noise * mottle)[:, None]
        col[:, 0] += 0.03 * look.redness * noise(x + 3.1, 45.0)
        red = base * np.array([1.02, 0.74, 0.72])
        ez, ey = self.eye_z, self.eye_y
        flush = np.zeros(len(x))
        for s in (1.0, -1.0):
            flush += _gauss(x, np.array([0.045 * s, ey - 0.035, ez - 0.005]), np.array([0.017, 0.015, 0.03]))
        if "nose_tip" in lm:
            flush += 0.8 * _gauss(x, lm["nose_tip"], np.array([0.011, 0.011, 0.02]))
        if "left_ear" in lm:
            ear = lm["left_ear"]
            lateral = smoothstep((np.abs(x[:, 0]) - (abs(float(ear[0])) - 0.02)) / 0.01)
            flush += 0.7 * lateral * _gauss(x[:, 1:], ear[1:], np.array([0.025, 0.025]))
        col = _mix(col, red, look.redness * np.clip(flush, 0, 1))
        for c in self.eye_centres:  # slightly darker, cooler skin around the eyes
            ring = _gauss(x[:, :2], c[:2], np.array([0.02, 0.014])) * (x[:, 2] > c[2] - 0.01)
            col = _mix(col, base * np.array([0.78, 0.72, 0.74]), 0.35 * ring)
        if look.freckles > 0 and "nose_tip" in lm:
            area = _gauss(x[:, :2], lm["nose_tip"][:2] + [0.0, 0.012], np.array([0.045, 0.022]))
            area = area * (x[:, 2] > ez - 0.02)
            dots = smoothstep((noise(x + 11.0, 380.0) - 0.35) / 0.2)
            col = _mix(col, base * np.array([0.8, 0.62, 0.5]), look.freckles * 0.55 * area * dots)
        if look.stubble > 0 and "chin" in lm and "nose_tip" in lm and "left_ear" in lm:
            ear_x = abs(float(lm["left_ear"][0]))
            below = smoothstep((float(lm["nose_tip"][1]) - 0.012 - x[:, 1]) / 0.006)
            cheek = smoothstep((ey - 0.045 - x[:, 1]) / 0.012)
            upper = np.maximum(below * smoothstep((0.035 - np.abs(x[:, 0])) / 0.01), cheek)
            lateral = smoothstep((ear_x - 0.022 - np.abs(x[:, 0])) / 0.01)
            low = smoothstep((x[:, 1] - (float(lm["chin"][1]) - 0.035)) / 0.01)
            front = smoothstep((x[:, 2] - (float(lm["left_ear"][2]) + 0.02)) / 0.01)
            area = upper * lateral * low * front * (1.0 - self._lips(x))
            grain = 0.75 + 0.25 * noise(x + 5.0, 420.0)
            beard = 0.5 * base * np.array([0.85, 0.85, 0.9]) + 0.5 * np.asarray(look.brow_colour)
            col = _mix(col, beard, look.stubble * 0.45 * area * grain)
        if {"upper_lip", "lower_lip"} <= lm.keys():
            col = _mix(col, np.asarray(look.lip_colour), look.lip_strength * self._lips(x))
            col = _mix(col, MOUTH * base / max(float(base.mean()), 1e-3) * 0.6, self._mouth_inside(x))
        col = _mix(col, np.asarray(look.brow_colour), self._brows(x))
        return np.clip(col, 0.0, 1.0).astype(np.float32)

    def _lip_frame(self) -> tuple[np.ndarray, float, float, float]:
        lm = self.lm
        up, lo = lm["upper_lip"], lm["lower_lip"]
        half_w = abs(float(lm["mouth_left"][0])) if "mouth_left" in lm else 0.022
        corner_z = float(lm["mouth_left"][2]) if "mouth_left" in lm else float(up[2]) - 0.012
        centre = 0.5 * (up + lo)
        return centre, half_w, corner_z, float(up[1] - lo[1])

    def _lips(self, x: np.ndarray) -> np.ndarray:
        if not {"upper_lip", "lower_lip"} <= self.lm.keys():
            return np.zeros(len(x))
        centre, half_w, corner_z, gap = self._lip_frame()
        f = self.look.lip_fullness
        hw = half_w * 1.08
        hh = 0.5 * gap + 0.0055 * f
        e = np.hypot(x[:, 0] / hw, (x[:, 1] - centre[1] - 0.0005) / hh)
        return smoothstep((1.0 - e) / 0.3) * smoothstep((x[:, 2] - (corner_z - 0.008)) / 0.004)

    def _mouth_inside(self, x: np.ndarray) -> np.ndarray:
        centre, half_w, corner_z, gap = self._lip_frame()
        inside = smoothstep(((corner_z - 0.004) - x[:, 2]) / 0.004) * smoothstep((x[:, 2] - (corner_z - 0.045)) / 0.005)
        near = smoothstep((1.0 - np.hypot(x[:, 0] / (half_w * 1.1), (x[:, 1] - centre[1]) / 0.03)) / 0.2)
        return inside * near

    def _brows(self, x: np.ndarray) -> np.ndarray:
        look = self.look
        xa = np.abs(x[:, 0])
        t = (xa - 0.011) / 0.045  # 0 at the inner end, 1 at the tail
        centre_y = self.eye_y + 0.019 + look.brow_arch * (1.0 - ((t - 0.45) / 0.55) ** 2) - 0.004 * t
        half_h = 0.5 * look.brow_thickness * (1.0 - 0.5 * np.clip(t, 0, 1))
        across = smoothstep((half_h - np.abs(x[:, 1] - centre_y)) / 0.0015)
        along = smoothstep(t / 0.12) * smoothstep((1.0 - t) / 0.15)
        front = smoothstep((x[:, 2] - (self.eye_z - 0.004)) / 0.004)
        strands = 0.65 + 0.35 * self.noise(x * [1.0, 4.0, 1.0] + 9.0, 260.0)
        return look.brow_density * across * along * front * strands


@dataclass
class EyeFrames:
    """Posed eyeballs for colouring: centres (2, 3) and rest-to-posed rotations (2, 3, 3)."""

    centres: np.ndarray
    rotations: np.ndarray


class ScanColours:
    """The colour of any point on a synthetic scan's surface.

    Args:
        bust: the scan's SDF (its components classify points).
        skin_mesh: the posed skin mesh (closest points map back to template space).
        template_vertices: (V', 3) template positions of ``skin_mesh``'s vertices (β = 0 rest).
        skin: the template-space skin pattern.
        look: the identity's colours.
        eyes: the posed eyeballs.
        hair: the hair field (its rest-frame map and `HairParams` colours), or None.
    """

    def __init__(
        self,
        bust: BustSDF,
        skin_mesh: MeshSDF,
        template_vertices: np.ndarray,
        skin: SkinPattern,
        look: LookParams,
        eyes: EyeFrames,
        hair: HairSDF | None,
    ) -> None:
        self.bust, self.skin_mesh, self.template = bust, skin_mesh, np.asarray(template_vertices, np.float64)
        self.skin, self.look, self.eyes, self.hair = skin, look, eyes, hair
        self.noise = ValueNoise(look.seed + 1)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) float32 sRGB colours at (N, 3) surface points (model frame, metres)."""
        pts = np.asarray(points, np.float64)
        parts = self.bust.components(pts)
        names = ("head", "eyes", "body", "hair")
        dist = np.stack([parts[n] for n in names], axis=1).astype(np.float64)
        dist = np.where(np.isfinite(dist), dist, 1.0)
        tau = np.array([0.008, 0.0006, 0.008, 0.0012])  # softness of each part's border, metres
        logits = -(dist - dist.min(axis=1, keepdims=True)) / tau
        weights = np.exp(logits)
        weights /= weights.sum(axis=1, keepdims=True)
        out = np.zeros((len(pts), 3))
        painters = (self._head, self._eyes, self._body, self._hair)
        for k, paint in enumerate(painters):
            sel = np.nonzero(weights[:, k] > 1e-3)[0]
            if len(sel):
                out[sel] += weights[sel, k, None] * paint(pts[sel])
        return np.clip(out / np.maximum(weights.sum(axis=1, keepdims=True), 1e-9), 0.0, 1.0).astype(np.float32)

    def part_labels(self, points: np.ndarray) -> np.ndarray:
        """(N,) uint8 index into `PART_NAMES` of each surface point: the closest bust component.

        Eyes split by the nearer eyeball (left = the subject's left, +X, eye joint 3); the body is
        clothing where its top covers it, skin elsewhere.
        """
        pts = np.asarray(points, np.float64)
        parts = self.bust.components(pts)
        names = ("head", "eyes", "body", "hair")
        dist = np.stack([parts[n] for n in names], axis=1).astype(np.float64)
        dist = np.where(np.isfinite(dist), dist, 1.0)
        nearest = np.argmin(dist, axis=1)
        nearest[(dist[:, 1] < EYE_LABEL_DISTANCE) & (nearest == 0)] = 1  # the skin cap over an eyeball
        labels = np.zeros(len(pts), np.uint8)
        c = self.eyes.centres
        right = np.linalg.norm(pts - c[1], axis=1) < np.linalg.norm(pts - c[0], axis=1)
        labels[nearest == 1] = np.where(right[nearest == 1], 2, 1)
        labels[nearest == 3] = 3
        body = np.nonzero(nearest == 2)[0]
        if len(body):
            labels[body[self._cloth_mask(pts[body]) > 0.5]] = 4
        return labels

    def _head(self, pts: np.ndarray) -> np.ndarray:
        _, face, closest = self.skin_mesh.closest(pts)
        tri = self.skin_mesh.faces[face]
        v = self.skin_mesh.vertices
        w = barycentric(closest, v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
        x = np.einsum("nk,nkc->nc", w, self.template[tri])
        return self.skin(x)

    def _eyes(self, pts: np.ndarray) -> np.ndarray:
        c = self.eyes.centres
        which = (np.linalg.norm(pts - c[1], axis=1) < np.linalg.norm(pts - c[0], axis=1)).astype(int)
        d = pts - c[which]
        local = np.einsum("nji,nj->ni", self.eyes.rotations[which], d)  # R^T d
        local /= np.maximum(np.linalg.norm(local, axis=1, keepdims=True), 1e-9)
        angle = np.arccos(np.clip(local[:, 2], -1.0, 1.0))
        radial = np.arctan2(local[:, 1], local[:, 0])
        iris_col = np.asarray(self.look.eye_colour, np.float64)
        fibres = 0.8 + 0.35 * self.noise(np.stack([radial * 8.0, angle * 20.0, which * 5.0], axis=1), 1.0)
        iris = iris_col[None] * fibres[:, None] * (1.0 - 0.35 * smoothstep((angle - 0.7 * IRIS_ANGLE) / 0.1))[:, None]
        col = _mix(np.tile(SCLERA, (len(pts), 1)).astype(np.float64), np.array([0.75, 0.45, 0.42]),
                   0.25 * smoothstep((angle - 1.2) / 0.6))  # fmt: skip
        in_iris = smoothstep((IRIS_ANGLE - angle) / 0.03)
        col = col * (1.0 - in_iris[:, None]) + iris * in_iris[:, None]
        return _mix(col, PUPIL, smoothstep((PUPIL_ANGLE - angle) / 0.02))

    def _cloth_mask(self, pts: np.ndarray) -> np.ndarray:
        """(N,) in [0, 1]: how much the top covers each body point (0 for a bare neckline)."""
        look = self.look
        if look.neckline == "bare":
            return np.zeros(len(pts))
        p = self.bust.body.local(pts)
        x, y, z = p[:, 0], p[:, 1], p[:, 2]
        front = smoothstep((z - 0.0) / 0.03)
        edge = {"crew": -0.028, "v": -0.03, "scoop": -0.045}[look.neckline]
        line = edge - 0.012 * front + 0.01 * (1.0 - front)
        if look.neckline == "v":
            line = line - front * 0.07 * np.clip(1.0 - np.abs(x) / 0.06, 0.0, 1.0)
        elif look.neckline == "scoop":
            line = line - front * 0.035 * np.clip(1.0 - (x / 0.09) ** 2, 0.0, 1.0)
        return smoothstep((line - y) / 0.003)

    def _body(self, pts: np.ndarray) -> np.ndarray:
        look = self.look
        p = self.bust.body.local(pts)
        # the same mottling as the head's skin (same noise, a frame that agrees at the neck base)
        skin = (
            np.asarray(look.skin, np.float64)[None]
            * (1.0 + look.skin_noise * self.skin.noise.fbm(p, 28.0, octaves=3))[:, None]
        )
        if look.neckline == "bare":
            return skin
        cloth_mask = self._cloth_mask(pts)
        weave = 1.0 + 0.05 * self.noise(p + 2.0, 160.0) - 0.12 * smoothstep((self.noise(p + 4.0, 25.0) - 0.3) / 0.4)
        cloth = np.asarray(look.cloth_colour, np.float64)[None] * weave[:, None]
        return cloth * cloth_mask[:, None] + skin * (1.0 - cloth_mask[:, None])

    def _hair(self, pts: np.ndarray) -> np.ndarray:
        if self.hair is None:
            return np.tile(np.asarray(self.look.brow_colour, np.float64), (len(pts), 1))
        hp = self.hair.p
        q = self.hair.local(pts)
        c = self.hair.a.cranium_centre
        d = q - c
        polar = np.arccos(np.clip(d[:, 1] / np.maximum(np.linalg.norm(d, axis=1), 1e-9), -1.0, 1.0))
        azimuth = np.arctan2(d[:, 0], d[:, 2])
        # strands radiate from the crown: fast along the azimuth, slow along the polar angle
        sph = np.stack([np.cos(azimuth) * 60.0, np.sin(azimuth) * 60.0, polar * 6.0], axis=1)
        streak = smoothstep((self.hair.noise.fbm(sph, 1.0, octaves=2) + 0.1) / 0.6)
        col = _mix(np.tile(np.asarray(hp.colour, np.float64), (len(pts), 1)), hp.streak_colour, hp.streaks * streak)
        fine = self.hair.noise(sph * [3.0, 3.0, 1.0] + 1.0, 1.0)
        col = col * (0.88 + 0.12 * fine)[:, None]
        if hp.grey > 0:
            greys = hp.grey * (0.7 + 0.3 * self.hair.noise(sph * [4.0, 4.0, 2.0] + 2.0, 1.0))
            col = _mix(col, np.array([0.72, 0.71, 0.69]), greys)
        depth = np.clip((self.hair.a.ear_y - q[:, 1]) / 0.15, 0.0, 1.0)  # a little darker low down
        return col * (1.0 - 0.25 * depth)[:, None]


# ------------------------------------------------------------------------------------------ UV baking

ATLAS_PADDING = 2  # texels between charts in xatlas' packing (``padding`` dilates the colours past them)


def bake_texture(
    vertices: np.ndarray, faces: np.ndarray, colour_fn: object, size: int = 1024, padding: int = BAKE_PADDING
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unwrap a mesh with xatlas and bake a colour function into a texture.

    Args:
        vertices: (V, 3) float positions (model frame).
        faces: (F, 3) int triangles.
        colour_fn: callable (N, 3) points → (N, 3) sRGB floats, evaluated at texel centres.
        size: texture width and height, pixels.
        padding: texels of dilation around each chart (hides seams under bilinear filtering).

    Returns:
        (uvs (T, 2) float32 in [0, 1] with the origin bottom-left, uv_faces (F, 3) int32 into
        ``uvs``, image (size, size, 3) uint8 sRGB with row 0 at the top).
    """
    from scipy import ndimage

    from pipeline.geometry.uv import unwrap

    # charts 2 texels apart, never area-limited (a scan's atlas, not a LOD's); the face order is kept
    layout = unwrap(vertices, faces, size, ATLAS_PADDING, max_chart_fraction=None)
    uvs, uv_faces = layout.uvs, layout.uv_faces
    image = np.zeros((size, size, 3), np.float32)
    filled = np.zeros((size, size), bool)
    pix_uv = uvs.astype(np.float64) * size  # texel space, x right, y up
    tri_uv = pix_uv[uv_faces]  # (F, 3, 2)
    lo = np.floor(tri_uv.min(axis=1) - 0.5).astype(int)
    hi = np.ceil(tri_uv.max(axis=1) - 0.5).astype(int)
    lo = np.clip(lo, 0, size - 1)
    hi = np.clip(hi, 0, size - 1)
    counts = (hi[:, 0] - lo[:, 0] + 1) * (hi[:, 1] - lo[:, 1] + 1)
    chunk_faces = np.array_split(np.arange(len(faces)), max(1, int(counts.sum() // 2_000_000) + 1))
    verts = np.asarray(vertices, np.float64)
    for sel in chunk_faces:
        n = counts[sel]
        face = np.repeat(sel, n)
        start = np.repeat(np.cumsum(n) - n, n)
        k = np.arange(len(face)) - start
        w = hi[face, 0] - lo[face, 0] + 1
        px = lo[face, 0] + k % w
        py = lo[face, 1] + k // w
        centre = np.stack([px + 0.5, py + 0.5], axis=1)
        t = tri_uv[face]
        v0, v1 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        v2 = centre - t[:, 0]
        den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
        ok = np.abs(den) > 1e-12
        den = np.where(ok, den, 1.0)
        b1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
        b2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
        b0 = 1.0 - b1 - b2
        inside = ok & (b0 >= -1e-6) & (b1 >= -1e-6) & (b2 >= -1e-6)
        if not inside.any():
            continue
        face, px, py = face[inside], px[inside], py[inside]
        bary = np.stack([b0[inside], b1[inside], b2[inside]], axis=1)
        flat = (size - 1 - py) * size + px
        flat, first = np.unique(flat, return_index=True)
        face, bary = face[first], bary[first]
        p3 = np.einsum("nk,nkc->nc", bary, verts[np.asarray(faces)[face]])
        image.reshape(-1, 3)[flat] = colour_fn(p3)
        filled.reshape(-1)[flat] = True
    if filled.any():
        dist, (iy, ix) = ndimage.distance_transform_edt(~filled, return_indices=True)
        grow = (dist > 0) & (dist <= padding)
        image[grow] = image[iy[grow], ix[grow]]
    return uvs.astype(np.float32), uv_faces.astype(np.int32), np.round(np.clip(image, 0, 1) * 255).astype(np.uint8)
