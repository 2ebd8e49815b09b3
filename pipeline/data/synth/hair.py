"""Hair as a signed distance volume, attached to the head (the neck joint's frame).

Every hair field is defined in the head's **rest frame** (the identity-shaped template before
posing: metres, Y up, face towards +Z, origin at the root joint) and evaluated at
``q = A_neck⁻¹ · p``, where ``A_neck`` is the neck joint's rest-to-posed transform. The hair
therefore turns with the head; evaluating it at world points instead is the classic mistake that
leaves the hair behind when the neck rotates.

The scalp part of every style is a shell over the posed head surface, ``head(p) − t(q)``,
restricted to the region above a hairline ``H(φ)`` (φ = azimuth around the cranium, 0 = front),
with the thickness tapering to zero at the hairline. Families add volumes with smooth unions:
``bob``/``long`` a flared elliptic curtain cut at a length and kept off the face, ``bun`` a
sphere, ``ponytail`` a tapering capsule chain, ``curly`` a thick shell with curl noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.data.synth.noise import ValueNoise
from pipeline.data.synth.params import HairParams
from pipeline.data.synth.sdf import sdf_capsule, sdf_sphere, smooth_max, smooth_min, transform_points
from pipeline.model.head_model import HeadModel


@dataclass(frozen=True)
class HeadAnchors:
    """Reference points of one identity's head in its rest frame (metres).

    Attributes:
        top: (3,) top of the head.
        chin: (3,) chin (menton).
        nose: (3,) nose tip.
        ear_y: height of the ears' most lateral points.
        ear_z: their depth.
        eye_y: height of the eyeball centres.
        eye_z: depth of the eyeball centres.
        cranium_centre: (3,) centre of the cranium ellipsoid.
        cranium_radii: (3,) its radii (x, y, z).
    """

    top: np.ndarray
    chin: np.ndarray
    nose: np.ndarray
    ear_y: float
    ear_z: float
    eye_y: float
    eye_z: float
    cranium_centre: np.ndarray
    cranium_radii: np.ndarray

    @property
    def face_z(self) -> float:
        """Depth of the plane in front of which hanging hair is cut away from the face."""
        return self.ear_z + 0.45 * (self.eye_z - self.ear_z)


def _landmark(model: HeadModel, vertices: np.ndarray, name: str, fallback: np.ndarray) -> np.ndarray:
    if name in model.landmarks:
        return vertices[model.landmarks[name]].astype(np.float64)
    return fallback


def head_anchors(model: HeadModel, vertices: np.ndarray, joints: np.ndarray) -> HeadAnchors:
    """Anchors of a head from its rest (shaped, unposed) vertices.

    Args:
        model: the head model (landmarks, parts).
        vertices: (V, 3) rest vertices with the identity applied, metres.
        joints: (5, 3) rest joints regressed from them.

    Returns:
        The anchors; landmarks the model lacks are replaced by geometric estimates.
    """
    v = np.asarray(vertices, np.float64)
    skin = v if model.part_ids is None else v[model.part_ids == 0]
    top = _landmark(model, v, "head_top", skin[np.argmax(skin[:, 1])])
    nose = _landmark(model, v, "nose_tip", skin[np.argmax(skin[:, 2])])
    chin = _landmark(model, v, "chin", skin[np.argmin(skin[:, 1] - skin[:, 2])])
    ears = [model.landmarks.get(k) for k in ("left_ear", "right_ear")]
    if all(e is not None for e in ears):
        ear = v[ears].mean(axis=0)
    else:
        ear = np.array([0.0, 0.5 * (top[1] + chin[1]), skin[:, 2].mean()])
    eye = joints[3:5].mean(axis=0).astype(np.float64)
    ear_y, ear_z = float(ear[1]), float(ear[2])
    upper = skin[skin[:, 1] > ear_y + 0.03]
    rx = float(np.abs(upper[:, 0]).max()) if len(upper) else 0.07
    back = skin[skin[:, 1] > ear_y - 0.01]
    z_back = float(back[:, 2].min())
    forehead = skin[skin[:, 1] > eye[1] + 0.03]
    z_front = float(forehead[:, 2].max()) if len(forehead) else float(nose[2])
    cy = ear_y + 0.005
    centre = np.array([0.0, cy, 0.5 * (z_back + z_front)])
    radii = np.array([rx, float(top[1]) - cy, 0.5 * (z_front - z_back)])
    cap = skin[skin[:, 1] > cy]
    if len(cap):  # inflate so that the cranium vertices lie inside the ellipsoid
        rho = np.linalg.norm((cap - centre) / radii, axis=1)
        radii = radii * max(1.0, float(np.quantile(rho, 0.98)))
    return HeadAnchors(
        top=top,
        chin=chin,
        nose=nose,
        ear_y=ear_y,
        ear_z=ear_z,
        eye_y=float(eye[1]),
        eye_z=float(eye[2]),
        cranium_centre=centre,
        cranium_radii=radii,
    )


def smoothstep(x: np.ndarray) -> np.ndarray:
    """Cubic smoothstep of ``clip(x, 0, 1)``."""
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


class HairSDF:
    """The signed distance of one hairstyle at posed points.

    Args:
        params: the hairstyle (not ``bald``).
        anchors: the identity's head anchors (rest frame).
        neck_inverse: (4, 4) posed-to-rest transform of the neck joint (``A_neck⁻¹``).
    """

    def __init__(self, params: HairParams, anchors: HeadAnchors, neck_inverse: np.ndarray) -> None:
        if params.family == "bald":
            raise ValueError("bald hair has no volume; use hair=None")
        self.p = params
        self.a = anchors
        self.neck_inverse = np.asarray(neck_inverse, np.float64)
        self.noise = ValueNoise(params.seed)

    def local(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) posed points → the head's rest frame."""
        return transform_points(self.neck_inverse, points)

    def hairline(self, q: np.ndarray) -> np.ndarray:
        """(N,) height of the hairline below each rest-frame point's azimuth, metres."""
        a, p = self.a, self.p
        c = a.cranium_centre
        phi = np.degrees(np.abs(np.arctan2(q[:, 0] - c[0], q[:, 2] - c[2])))
        front = a.eye_y + 0.06 + p.recede
        temple = a.eye_y + 0.047 + 1.6 * p.recede
        if p.bangs:
            front, temple = a.eye_y + 0.024, a.eye_y + 0.032
        nape = a.ear_y - 0.05
        sideburn, over_ear, behind_ear = a.ear_y + 0.0, a.ear_y + 0.03, a.ear_y + 0.0
        if p.family == "curly":
            drop = 0.02 + 0.03 * p.length
            nape, behind_ear, over_ear = nape - drop, behind_ear - drop, over_ear - 0.4 * drop
        # the line wraps round the ear (≈ 90°) in an arch and drops to the nape at the back
        knots = [0.0, 30.0, 50.0, 72.0, 86.0, 100.0, 118.0, 150.0, 180.0]
        heights = [front, front + 0.25 * (temple - front), temple, sideburn, over_ear, over_ear, behind_ear,
                   nape + 0.008, nape]  # fmt: skip
        return np.interp(phi, knots, heights)

    def thickness(self, q: np.ndarray) -> np.ndarray:
        """(N,) hair thickness over the scalp at rest-frame points, metres (before the hairline taper)."""
        a, p = self.a, self.p
        c, r = a.cranium_centre, a.cranium_radii
        up = smoothstep((q[:, 1] - a.ear_y) / max(float(a.top[1]) - a.ear_y, 1e-3))
        t = p.side_thickness + (p.thickness - p.side_thickness) * up
        if p.family in ("side_part", "short", "bob", "long"):
            side = 1.0 if p.part >= 0 else -1.0
            x_part = p.part * r[0]
            away = 0.5 * (1.0 - np.tanh(side * (q[:, 0] - x_part) / 0.03))
            t = t * (1.0 + p.sweep * away * up)
            on_top = smoothstep((q[:, 1] - (c[1] + 0.45 * r[1])) / 0.02) * smoothstep(
                (q[:, 2] - (c[2] - 0.3 * r[2])) / 0.02
            )
            groove = np.exp(-(((q[:, 0] - x_part) / 0.005) ** 2)) * on_top
            t = t * (1.0 - 0.55 * groove * (p.family != "short"))
        if p.curl_amplitude > 0:
            n = self.noise.fbm(q, p.curl_frequency, octaves=2)
            curls = 1.0 - 2.0 * np.abs(n) if p.family == "curly" else n
            t = t + p.curl_amplitude * curls
        return t

    def __call__(self, points: np.ndarray, head: np.ndarray) -> np.ndarray:
        """(N,) signed distance of the hair.

        Args:
            points: (N, 3) posed points (model frame), metres.
            head: (N,) the posed head's signed distance at those points.
        """
        q = self.local(points)
        p = self.p
        line = self.hairline(q)
        above = q[:, 1] - line
        taper = smoothstep(above / (0.018 if p.family == "curly" else 0.012))
        shell = np.maximum(head - self.thickness(q) * taper, -above)
        if p.family in ("bob", "long", "curly"):
            shell = smooth_min(shell, self._hanging(q), 0.012)
        elif p.family == "bun":
            shell = smooth_min(shell, self._bun(q), 0.012)
        elif p.family == "ponytail":
            shell = smooth_min(shell, self._ponytail(q), 0.01)
        return shell.astype(np.float32)

    def envelope(self, q: np.ndarray, grow_side: float, grow_top: float, grow_front: float) -> np.ndarray:
        """(N,) distance bound to the cranium ellipsoid grown by the given amounts, extruded downwards.

        Above the cranium centre it is an ellipsoid whose front and back depths differ (a thin
        layer over the forehead, a fuller one at the back); below the centre the equator's section
        continues straight down, which is how hanging hair falls.
        """
        c, r = self.a.cranium_centre, self.a.cranium_radii
        d = q - c
        d[:, 1] = np.maximum(d[:, 1], 0.0)
        below = np.clip(-(q[:, 1] - c[1]) / 0.1, 0.0, None)
        flare = 1.0 + (0.1 if self.p.family == "bob" else 0.03) * below
        rz = np.where(d[:, 2] > 0, r[2] + grow_front, r[2] + grow_side) * flare
        rx = (r[0] + grow_side) * flare
        ry = r[1] + grow_top
        k0 = np.sqrt((d[:, 0] / rx) ** 2 + (d[:, 1] / ry) ** 2 + (d[:, 2] / rz) ** 2)
        k1 = np.sqrt((d[:, 0] / rx**2) ** 2 + (d[:, 1] / ry**2) ** 2 + (d[:, 2] / rz**2) ** 2)
        return k0 * (k0 - 1.0) / np.maximum(k1, 1e-9)

    def _hanging(self, q: np.ndarray) -> np.ndarray:
        """Bob, long and curly volume: the grown envelope, cut at a length and kept off the face."""
        p, a = self.p, self.a
        c = a.cranium_centre
        grow = p.side_thickness + p.volume
        if p.family == "curly":
            env = self.envelope(q, p.thickness + p.volume, p.thickness, 0.5 * p.thickness)
        else:
            env = self.envelope(q, grow, p.thickness, 0.5 * p.thickness)
        chin_y = float(a.chin[1])
        bottom = float(np.interp(p.length, [0.0, 1.0, 2.0, 3.0], [a.ear_y, chin_y, chin_y - 0.08, chin_y - 0.16]))
        ends = bottom + 0.008 * self.noise(q * [1.0, 0.0, 1.0], 60.0)
        env = smooth_max(env, ends - q[:, 1], 0.01)
        z_cut = np.full(len(q), a.face_z)
        if p.family == "long":  # below the chin the hair falls behind the shoulders
            fall = np.clip((chin_y - q[:, 1]) / 0.06, 0.0, 1.0)
            z_cut = z_cut + fall * (c[2] - 0.03 - a.face_z)
        front_line = float(self.hairline(np.array([[c[0], c[1], c[2] + 1.0]]))[0])
        face = smooth_max(z_cut - q[:, 2], q[:, 1] - front_line, 0.01)  # negative in front of the face
        env = smooth_max(env, -face, 0.012)
        if p.curl_amplitude > 0:
            env = env + p.curl_amplitude * (1.0 - 2.0 * np.abs(self.noise.fbm(q + 0.5, p.curl_frequency, octaves=2)))
        if p.family != "curly":  # a sheet below the cranium, not a solid block
            inner = -(env + grow + 0.012)
            env = smooth_max(env, np.where(q[:, 1] < c[1] - 0.01, inner, -1.0), 0.006)
        return env

    def _bun(self, q: np.ndarray) -> np.ndarray:
        p, a = self.p, self.a
        c, r = a.cranium_centre, a.cranium_radii
        e = p.bun_elevation
        surface = c + np.array([0.0, r[1] * np.sin(e), -r[2] * np.cos(e)])
        outward = np.array([0.0, np.sin(e) / r[1], -np.cos(e) / r[2]])
        outward /= np.linalg.norm(outward)
        centre = surface + outward * (p.thickness + 0.55 * p.bun_radius)
        return sdf_sphere(q, centre, p.bun_radius) + 0.002 * self.noise(q, 90.0)

    def _ponytail(self, q: np.ndarray) -> np.ndarray:
        p, a = self.p, self.a
        c, r = a.cranium_centre, a.cranium_radii
        e = p.tail_elevation
        root = c + np.array([0.0, r[1] * np.sin(e), -r[2] * np.cos(e)])
        n_seg = 4
        angles = np.linspace(0.25, 1.45, n_seg)  # from backwards-down to nearly straight down
        pts = [root]
        for ang in angles:
            step = p.tail_length / n_seg
            pts.append(pts[-1] + step * np.array([0.0, -np.sin(ang), -np.cos(ang)]))
        radii = np.linspace(0.75 * p.tail_radius, 0.4 * p.tail_radius, n_seg + 1)
        radii[1] = p.tail_radius
        out = None
        for k in range(n_seg):
            seg = sdf_capsule(q, pts[k], pts[k + 1], radii[k], radii[k + 1])
            out = seg if out is None else smooth_min(out, seg, 0.01)
        assert out is not None
        return out + 0.0015 * self.noise(q, 80.0)


def hair_bounds(params: HairParams, anchors: HeadAnchors) -> tuple[np.ndarray, np.ndarray]:
    """A conservative rest-frame bounding box (lo (3,), hi (3,)) of the hair, metres."""
    c, r = anchors.cranium_centre, anchors.cranium_radii
    grow = params.thickness + params.volume + 2 * params.curl_amplitude + 0.02
    lo = c - r - grow
    hi = c + r + grow
    if params.family in ("bob", "long", "curly"):
        lo[1] = min(lo[1], float(anchors.chin[1]) - 0.2)
    if params.family == "bun":
        lo[2] -= 2.5 * params.bun_radius
    if params.family == "ponytail":
        lo[2] -= params.tail_length
        lo[1] -= params.tail_length
    return lo, hi
