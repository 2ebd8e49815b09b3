"""The fields of one avatar as plain numpy callables: the one place a GANHead meets the geometry.

`pipeline.geometry` takes the model as callables on (N, 3) float32 **model-frame** points in the
subject's canonical-with-β space (FLAME ×6, `pipeline.model.deformer.ModelFrame`):

- ``occupancy(x) -> (N,)`` logits of G at D(x, β), positive inside;
- ``color(x) -> (N, 3)`` T at D(x, β) in [0, 1] (T's [−1, 1] output · 0.5 + 0.5, the scans'
  sRGB-encoded values), conditioned on the canonical pose (jaw 0.2 rad, ψ = 0);
- ``normal(x) -> (N, 3)`` N's unit detail normals (neutral canonical space);
- ``bases(x) -> (W (N, 5), E (N, 3, 50), P (N, 36, 3))`` C at D(x, β), model-frame units.

`GanheadFields` builds them from a model, its codes and β; `TemplateFields` builds analytic ones
from the head model's template (posed to the canonical pose) for benches and checks without a
trained checkpoint: occupancy = signed distance (sign from the fast winding number), colour and
normals from the template, bases from FLAME's own skin weights, expression and pose shapes.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from pipeline.geometry.bake import interpolate, locate, surface_locator
from pipeline.model.deformer import ModelFrame
from pipeline.model.flame import FlameLayer, canonical_pose
from pipeline.model.ganhead import GANHead
from pipeline.model.generator import sample_volume
from pipeline.model.head_model import N_IDENTITY_TOTAL, HeadModel
from pipeline.model.inference import ROWS, FoldedLinear, FoldedMLP
from pipeline.model.presets import N_EXPRESSION, POSE_FEATURE_DIM

DEFAULT_CHUNK = ROWS  # points per network call (`pipeline.model.inference.ROWS`: cache-sized row blocks)
EYES = ("left_eye", "right_eye")
LEFT_EYE_JOINT, RIGHT_EYE_JOINT = 3, 4


@dataclass
class AvatarFields:
    """Everything the geometry needs from the model for one avatar.

    Attributes:
        occupancy: (N, 3) float32 model-frame points → (N,) logits, positive inside.
        color: (N, 3) points → (N, 3) float in [0, 1].
        normal: (N, 3) points → (N, 3) unit detail normals.
        bases: (N, 3) points → W (N, 5), E (N, 3, 50), P (N, 36, 3), model-frame units.
        surface: (N, 3) points → ((N, 3) colour, (N, 3) normal) in one pass (what the bake uses;
            shares G's and N's evaluation between the two).
        frame: model frame ↔ metres.
        flame_vertices: (V, 3) float64 the subject's FLAME in the canonical pose, model frame
            (where the extraction grid is placed).
        joints: (5, 3) float64 rest joints J(β), metres, asset frame.
        betas: (100,) float64 identity β.
        anchors: part name → (3,) model-frame point (the eye joints at the canonical pose).
        parts: (N, 3) points → (N,) int part label (`pipeline.asset.AVATAR_PARTS`) of the model's
            part head, or None when the model has none.
        eyeballs: the explicit eyeballs the asset gets (model frame), empty without a part head.
    """

    occupancy: Callable[[np.ndarray], np.ndarray]
    color: Callable[[np.ndarray], np.ndarray]
    normal: Callable[[np.ndarray], np.ndarray]
    bases: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
    surface: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
    frame: ModelFrame
    flame_vertices: np.ndarray
    joints: np.ndarray
    betas: np.ndarray
    anchors: dict[str, np.ndarray] = field(default_factory=dict)
    parts: Callable[[np.ndarray], np.ndarray] | None = None
    eyeballs: list[Eyeball] = field(default_factory=list)


@dataclass(frozen=True)
class Eyeball:
    """An explicit eyeball: a sphere rigid on its eye joint, gaze along +Z at the canonical pose.

    Attributes:
        part: ``left_eye`` or ``right_eye``.
        centre: (3,) model-frame centre (the eye joint at the canonical pose).
        radius: model units.
        joint: its joint index (3 or 4).
        iris: (3,) sRGB iris colour in [0, 1].
    """

    part: str
    centre: np.ndarray
    radius: float
    joint: int
    iris: np.ndarray

    def contains(self, points: np.ndarray, slack: float = 1.03) -> np.ndarray:
        """(N,) bool: points on or inside the sphere (radius × ``slack``)."""
        return np.linalg.norm(np.asarray(points, np.float64) - self.centre, axis=1) < self.radius * slack


def _canonical_flame(layer: FlameLayer, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V, 3) canonical-pose vertices, (5, 3) rest joints and (5, 3) posed joints, the layer's frame."""
    with torch.no_grad():
        beta = torch.as_tensor(betas, dtype=layer.v_template.dtype)[None]
        out = layer(beta, None, canonical_pose(1, layer.v_template.dtype))
    return (
        out.vertices[0].double().numpy(),
        out.rest_joints[0].double().numpy(),
        out.joints[0].double().numpy(),
    )


def _as_betas(betas: np.ndarray | None) -> np.ndarray:
    beta = np.zeros(100) if betas is None else np.asarray(betas, dtype=np.float64).reshape(-1)
    if beta.shape[0] > 100 or not np.isfinite(beta).all():
        raise ValueError(f"betas: expected at most 100 finite values, got {beta.shape[0]}")
    return np.pad(beta, (0, 100 - beta.shape[0]))


def _row_keys(points: np.ndarray) -> np.ndarray:
    """(N,) uint64 hash of each (N, 3) float32 row's bits (equal rows, equal keys)."""
    bits = np.ascontiguousarray(points, dtype=np.float32).view(np.uint32).astype(np.uint64)
    return (bits[:, 0] << np.uint64(32) | bits[:, 1]) ^ (bits[:, 2] * np.uint64(0x9E3779B97F4A7C15))


# the last few avatars' feature volumes: key → (weak references to the model and its generator's weights, volume)
_VOLUMES: OrderedDict[tuple, tuple[list[weakref.ref], torch.Tensor]] = OrderedDict()
_VOLUMES_KEPT = 2


def _feature_volume(model: GANHead, z_shape: torch.Tensor) -> torch.Tensor:
    """G's feature volume of ``z_shape``, computed once per process for the stages of one avatar.

    The extract, bake and rig stages each build the avatar's fields; the volume (a 3-D
    convolution stack, about a third of a second) is remembered by the model, its generator's
    weights (the same live tensors, storage and in-place version), the code and the thread count.
    """
    params = list(model.generator.parameters())
    weights = tuple((id(p), p.data_ptr(), p._version) for p in params)
    code = (z_shape.dtype, tuple(z_shape.shape), z_shape.cpu().numpy().tobytes())
    key = (id(model), weights, code, torch.get_num_threads())
    known = _VOLUMES.get(key)
    alive = known is not None and all(r() is o for r, o in zip(known[0], [model, *params], strict=True))
    if not alive:  # new, or an id reused by another model after the first was freed
        refs = [weakref.ref(o) for o in (model, *params)]
        _VOLUMES[key] = (refs, model.feature_volume(z_shape))
        while len(_VOLUMES) > _VOLUMES_KEPT:
            _VOLUMES.popitem(last=False)
    _VOLUMES.move_to_end(key)
    return _VOLUMES[key][1]


class GanheadFields:
    """Callables of one avatar of a `GANHead` (evaluated without autograd, in chunks).

    Args:
        model: the model (any device; it is put in eval mode).
        z_shape: (n_s,) shape code.
        z_detail: (n_d,) detail code.
        z_color: (n_c,) colour code.
        betas: (≤100,) identity β (None = 0).
        chunk: points per network call.
    """

    def __init__(
        self,
        model: GANHead,
        z_shape: np.ndarray,
        z_detail: np.ndarray,
        z_color: np.ndarray,
        betas: np.ndarray | None = None,
        chunk: int = DEFAULT_CHUNK,
    ) -> None:
        self.model = model.eval()
        param = next(model.parameters())
        self.device, self.dtype = param.device, param.dtype
        self.chunk = int(chunk)
        self.betas = _as_betas(betas)

        def tensor(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, dtype=np.float32).reshape(1, -1), dtype=self.dtype, device=self.device)

        self.z_shape, self.z_detail, self.z_color = tensor(z_shape), tensor(z_detail), tensor(z_color)
        self.beta_t = tensor(self.betas)
        self._folded: _FoldedNets | None = None
        self._shape_memo: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        with torch.no_grad():
            self.volume = _feature_volume(model, self.z_shape)
            self.thetas = model.subject(self.beta_t).thetas
        layer = model.deformer.flame
        vertices, rest_joints, posed_joints = _canonical_flame(layer, self.betas)
        frame = model.frame
        self.fields = AvatarFields(
            occupancy=self.occupancy,
            color=self.color,
            normal=self.normal,
            bases=self.bases,
            surface=self.surface,
            frame=frame,
            flame_vertices=vertices,
            joints=np.asarray(frame.to_metres(rest_joints), dtype=np.float64),
            betas=self.betas,
            anchors={EYES[0]: posed_joints[LEFT_EYE_JOINT], EYES[1]: posed_joints[RIGHT_EYE_JOINT]},
        )
        if model.part_net is not None and model.template_prior is not None:
            self.fields.parts = self.parts
            radii = model.template_prior.surface.eye_radii
            joints = (LEFT_EYE_JOINT, RIGHT_EYE_JOINT)
            centres = [posed_joints[j] for j in joints]
            iris = self._iris_colour(centres, radii)
            self.fields.eyeballs = [
                Eyeball(EYES[k], np.asarray(centres[k], np.float64), float(radii[k]), joints[k], iris)
                for k in range(2)
                if radii[k] > 0
            ]

    def _iris_colour(self, centres: list[np.ndarray], radii: np.ndarray) -> np.ndarray:
        """The model's colour in front of the pupils (what the scans show there), darkened to an iris tone."""
        probe = np.stack([c + [0.0, 0.0, 1.05 * r] for c, r in zip(centres, radii, strict=True)]).astype(np.float32)
        rgb = self.surface(probe)[0].astype(np.float64).mean(axis=0)
        luminance = float(rgb @ [0.2126, 0.7152, 0.0722])
        return np.clip(rgb * min(1.0, 0.3 / max(luminance, 1e-3)), 0.02, 1.0)

    def parts(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) model-frame points → (N,) int32 argmax of the part head at D(x, β)."""
        if len(points) == 0:
            return np.zeros(0, np.int32)
        net = self._net()

        def run(x: torch.Tensor) -> list[torch.Tensor]:
            x_n = net.neutral(x)
            _, feature = net.occupancy(x_n)
            assert feature is not None
            return [net.part(feature).argmax(dim=-1).to(torch.float32), x_n, feature]

        labels, x_n, feature = self._chunks(points, run)
        self._shape_memo = (np.array(points, dtype=np.float32), x_n, feature)  # `surface` at these points reuses them
        return labels.astype(np.int32)

    def _remembered(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Rows of ``points`` the last `parts` call evaluated D and G at: (N,) bool hit, and their x_n and G feature."""
        if self._shape_memo is None:
            return None
        known, x_n, feature = self._shape_memo
        pts = np.ascontiguousarray(points, dtype=np.float32)
        key_known, key = _row_keys(known), _row_keys(pts)
        order = np.argsort(key_known, kind="stable")
        pos = np.minimum(np.searchsorted(key_known[order], key), len(order) - 1)
        row = order[pos]
        hit = (key_known[row] == key) & np.all(known[row] == pts, axis=1)  # exact rows only
        if not hit.any():
            return None
        return hit, x_n[row[hit]], feature[row[hit]]

    def flops_per_point(self, query: str = "occupancy") -> int:
        """Matrix-product FLOPs per point of the ``occupancy`` or ``surface`` query (`ganhead bench`)."""
        return self._net().flops_per_point(query)

    def _net(self) -> _FoldedNets:
        if self._folded is None:
            self._folded = _FoldedNets(self.model, self.volume, self.z_detail, self.z_color, self.thetas, self.beta_t)
        return self._folded

    def _rigid_eyes(self, points: np.ndarray) -> list[tuple[Eyeball, np.ndarray]]:
        return [(eye, np.nonzero(eye.contains(points))[0]) for eye in self.fields.eyeballs]

    def _chunks(self, points: np.ndarray, fn: Callable[..., list[torch.Tensor]], *rows: np.ndarray) -> list[np.ndarray]:
        """``fn`` on (n, 3) row blocks of ``points`` (n ≤ ``chunk``; and the same rows of ``rows``), outputs joined."""
        pts = torch.from_numpy(np.ascontiguousarray(points, dtype=np.float32))
        more = [torch.from_numpy(np.ascontiguousarray(r, dtype=np.float32)) for r in rows]
        parts: list[list[np.ndarray]] = []
        with torch.inference_mode():
            for s in range(0, len(pts), self.chunk):
                block = [t[s : s + self.chunk].to(device=self.device, dtype=self.dtype) for t in (pts, *more)]
                outs = fn(*block)
                parts.append([o.float().cpu().numpy() for o in outs])
        if not parts:
            return []
        return [np.concatenate([p[k] for p in parts]) for k in range(len(parts[0]))]

    def occupancy(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) float32 model-frame points → (N,) float32 logits of G at D(x, β)."""
        if len(points) == 0:
            return np.zeros(0, np.float32)
        net = self._net()
        return self._chunks(points, lambda x: [net.occupancy(net.neutral(x), feature=False)[0]])[0]

    def surface(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) points → (N, 3) colour in [0, 1] and (N, 3) unit detail normals (one G, N, T pass)."""
        if len(points) == 0:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
        net = self._net()

        def run(x: torch.Tensor) -> list[torch.Tensor]:
            rgb, normal = net.surface(net.neutral(x))
            return [(rgb * 0.5 + 0.5).clamp(0.0, 1.0), normal]

        memo = self._remembered(points)
        if memo is None:
            color, normal = self._chunks(points, run)
        else:  # the composed surface's skin points were labelled by `parts`: only N and T run there
            hit, x_n, feature = memo

            def heads(x_n: torch.Tensor, f_s: torch.Tensor) -> list[torch.Tensor]:
                rgb, normal = net.surface_at(x_n, f_s)
                return [(rgb * 0.5 + 0.5).clamp(0.0, 1.0), normal]

            color = np.zeros((len(points), 3), np.float32)
            normal = np.zeros((len(points), 3), np.float32)
            color[hit], normal[hit] = self._chunks(x_n, heads, feature)
            if not hit.all():
                color[~hit], normal[~hit] = self._chunks(np.asarray(points)[~hit], run)
        for eye, idx in self._rigid_eyes(points):
            if len(idx):
                color[idx], normal[idx] = paint_eye(points[idx], eye)
        return color, normal

    def color(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points → (N, 3) float32 albedo in [0, 1] (T at D(x, β), canonical pose)."""
        return self.surface(points)[0]

    def normal(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points → (N, 3) float32 unit detail normals (N at D(x, β))."""
        return self.surface(points)[1]

    def bases(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) points → W (N, 5), E (N, 3, 50), P (N, 36, 3) float32 of C at D(x, β), model units.

        E is scaled by the part field's `GANHead.expression_gate` (hair and clothing do not follow
        expressions); eyeball vertices are made rigid by their part (`pipeline.stages._rigging.lod_bases`).
        """
        if len(points) == 0:
            return np.zeros((0, 5), np.float32), np.zeros((0, 3, 50), np.float32), np.zeros((0, 36, 3), np.float32)
        net = self._net()

        def run(x: torch.Tensor) -> list[torch.Tensor]:
            x_n = net.neutral(x)
            weights, expr, pose = net.bases(x_n)
            return [weights, expr * net.expression_gate(x_n)[:, None, None], pose]

        w, e, p = self._chunks(points, run)
        return w, e, p


class _FoldedNets:
    """The networks of one avatar frozen for inference (`pipeline.model.inference`): D, G, N, T, C, parts.

    Every method takes and returns 2-D tensors: (n, 3) model-frame points, (n, ...) values; each
    equals the `GANHead` method it stands for (up to float rounding) with this avatar's codes.
    """

    def __init__(
        self,
        model: GANHead,
        volume: torch.Tensor,
        z_detail: torch.Tensor,
        z_color: torch.Tensor,
        thetas: torch.Tensor,
        betas: torch.Tensor,
    ) -> None:
        self.model = model
        self.volume = volume
        self.z_color = z_color
        self.deshape = FoldedMLP(model.deshape_net.mlp, [betas])
        self.occ = FoldedMLP(model.occupancy_net.mlp, [None])
        self.nrm = FoldedMLP(model.normal_net.mlp, [z_detail, None])
        self.rgb = FoldedMLP(model.color_net.mlp, [z_color, thetas, None, None])
        bases = model.bases_net
        self.bases_mlp = FoldedMLP(bases.mlp)
        self.bases_head = FoldedLinear(bases.head)
        self.soft_blend = bases.soft_blend
        prior = model.template_prior if model.preset.template_prior else None
        self.prior = None
        if prior is not None:  # the prior's float16 grid, widened once instead of at every call
            self.prior = (prior.grid.float()[None, None].contiguous(), prior.lo.float(), prior.hi.float())
        self.uv_colour = bool(model.preset.uv_components) and model.template_prior is not None
        self.part_layers = None
        if model.part_net is not None:
            first, _, last = model.part_net
            self.part_layers = (FoldedLinear(first), FoldedLinear(last))

    def flops_per_point(self, query: str) -> int:
        """Matrix-product FLOPs per point of ``occupancy`` (D + G) or ``surface`` (D + G + N + T, parts)."""
        total = self.deshape.flops_per_point + self.occ.flops_per_point
        if query == "surface":
            total += self.nrm.flops_per_point + self.rgb.flops_per_point
            if self.uv_colour and self.part_layers is not None:
                total += sum(layer.flops_per_point for layer in self.part_layers)
        return total

    def neutral(self, x_c: torch.Tensor) -> torch.Tensor:
        """D: (n, 3) canonical-with-β points → (n, 3) neutral points."""
        return x_c + self.deshape(x_c).out

    def occupancy(self, x_n: torch.Tensor, feature: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """G: (n,) logits (positive inside) and (n, F_s) feature (None when ``feature`` is False)."""
        out = self.occ(x_n, [sample_volume(self.volume, x_n[None])[0]])
        logit = out.out[:, 0]
        if self.prior is not None:  # `TemplatePrior.logit`
            grid, lo, hi = self.prior
            norm = (x_n.reshape(1, -1, 1, 1, 3) - lo) / (hi - lo) * 2.0 - 1.0
            prior = F.grid_sample(grid, norm, mode="bilinear", padding_mode="border", align_corners=True)
            logit = logit + prior.reshape(-1)
        return logit, (out.feature if feature else None)

    def part(self, shape_feature: torch.Tensor) -> torch.Tensor:
        """(n, F_s) G feature → (n, part_classes) part logits."""
        assert self.part_layers is not None
        first, last = self.part_layers
        return last(first(shape_feature).relu_())

    def surface(self, x_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """T's raw RGB (n, 3) in [−1, 1] and N's unit normals (n, 3) at neutral points."""
        _, f_s = self.occupancy(x_n)
        assert f_s is not None
        return self.surface_at(x_n, f_s)

    def surface_at(self, x_n: torch.Tensor, f_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """`surface` given G's feature (n, F_s) at the neutral points."""
        nrm = self.nrm(x_n, [f_s])
        normal = F.normalize(nrm.out, dim=-1)
        rgb = self.rgb(x_n, [f_s, nrm.feature]).out
        if self.uv_colour:
            rgb = self.model._blend_uv_colour(rgb[None], x_n[None], self.z_color, f_s[None])[0]
        return rgb, normal

    def bases(self, x_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """C: W (n, 5), E (n, 3, 50), P (n, 36, 3) at neutral points."""
        out = self.bases_mlp(x_n)
        weights = torch.softmax(self.soft_blend * out.out, dim=-1)
        head = self.bases_head(out.feature)
        n_pose = POSE_FEATURE_DIM * 3
        pose = head[:, :n_pose].reshape(-1, POSE_FEATURE_DIM, 3)
        expr = head[:, n_pose:].reshape(-1, 3, N_EXPRESSION)
        return weights, expr, pose

    def expression_gate(self, x_n: torch.Tensor) -> torch.Tensor:
        """(n,) (1 − p(hair) − p(clothing)) × reach (`GANHead.expression_gate`); 1 without a part head."""
        if self.part_layers is None:
            return torch.ones(x_n.shape[0], dtype=x_n.dtype)
        _, f_s = self.occupancy(x_n)
        assert f_s is not None
        probs = torch.softmax(self.part(f_s), dim=-1)
        return (1.0 - probs[:, 3] - probs[:, 4]).clamp(0.0, 1.0) * self.model.expression_reach(x_n)


SCLERA = np.array([0.88, 0.86, 0.83])
PUPIL = np.array([0.02, 0.02, 0.025])
IRIS_ANGLE, PUPIL_ANGLE = 0.42, 0.16  # radians from the gaze axis on a ~12 mm eyeball


def paint_eye(points: np.ndarray, eye: Eyeball) -> tuple[np.ndarray, np.ndarray]:
    """Albedo (N, 3) in [0, 1] and outward unit normals (N, 3) of an eyeball at (N, 3) model-frame points.

    Sclera with a warm rim, an iris of ``eye.iris`` with radial fibres and a dark limbal ring, a
    black pupil; angles from the gaze axis (+Z at the canonical pose).
    """
    d = np.asarray(points, np.float64) - eye.centre
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    angle = np.arccos(np.clip(d[:, 2], -1.0, 1.0))
    around = np.arctan2(d[:, 1], d[:, 0])

    def step(x: np.ndarray) -> np.ndarray:
        t = np.clip(x, 0.0, 1.0)
        return t * t * (3.0 - 2.0 * t)

    colour = SCLERA[None] * (1.0 - 0.25 * step((angle - 1.1) / 0.7))[:, None]
    colour = colour + np.array([0.05, -0.03, -0.03]) * step((angle - 0.9) / 0.5)[:, None]
    fibres = 0.8 + 0.25 * np.cos(around * 23.0) * np.cos(around * 7.0 + angle * 30.0)
    iris = eye.iris[None] * fibres[:, None] * (1.0 - 0.45 * step((angle - 0.8 * IRIS_ANGLE) / 0.08))[:, None]
    in_iris = step((IRIS_ANGLE - angle) / 0.025)[:, None]
    colour = colour * (1.0 - in_iris) + iris * in_iris
    in_pupil = step((PUPIL_ANGLE - angle) / 0.02)[:, None]
    colour = colour * (1.0 - in_pupil) + PUPIL[None] * in_pupil
    return np.clip(colour, 0.0, 1.0).astype(np.float32), d.astype(np.float32)


def ganhead_fields(
    model: GANHead,
    z_shape: np.ndarray,
    z_detail: np.ndarray,
    z_color: np.ndarray,
    betas: np.ndarray | None = None,
    chunk: int = DEFAULT_CHUNK,
) -> AvatarFields:
    """`AvatarFields` of one avatar of ``model`` (see `GanheadFields`)."""
    return GanheadFields(model, z_shape, z_detail, z_color, betas, chunk).fields


# ----------------------------------------------------------------------------------- analytic


def template_fields(
    head_model: HeadModel,
    frame: ModelFrame | None = None,
    betas: np.ndarray | None = None,
    *,
    samples: int = 400_000,
    slope: float = 50.0,
    cap: float = 0.05,
    lattice: int | None = None,
    seed: int = 0,
) -> AvatarFields:
    """Analytic fields of the head model's template in GANHead's canonical pose.

    Occupancy logit = ``slope`` × signed distance clamped to ±``cap`` (model units; distance to
    dense surface samples by kd-tree, sign from libigl's fast winding number, so the open neck
    closes where the winding number crosses 1/2), optionally sampled once on a ``lattice``³ grid
    and interpolated trilinearly (a smoother, much cheaper field for benches); colour =
    `pipeline.head_asset.albedo_vertex_colors` (skin, lips, eyes) and normals = the template's
    vertex normals, both interpolated at the nearest template point; bases = FLAME's own W,
    expression shapes (columns 300..349) and pose correctives of the nearest template vertex, in
    model units. A stand-in for a trained GANHead, with the same frames and units.

    Args:
        head_model: the FLAME-layout head model (metres).
        frame: model frame; None = `ModelFrame.for_head_model`.
        betas: (≤100,) identity β (None = 0).
        samples: surface samples for the distance.
        slope: logit per model unit of signed distance.
        cap: distances are clamped to this (model units); far from the surface only the sign matters.
        lattice: sample the signed distance on this many points per axis (over 1.5× the template's
            largest extent) and interpolate; None = evaluate exactly at every query.
        seed: sampling seed.

    Returns:
        `AvatarFields`.
    """
    import igl
    import trimesh
    from scipy.spatial import cKDTree

    from pipeline.geometry.attributes import vertex_normals
    from pipeline.head_asset import albedo_vertex_colors

    frame = frame or ModelFrame.for_head_model(head_model)
    beta = _as_betas(betas)
    layer = FlameLayer(head_model)
    verts_m, rest_joints_m, posed_joints_m = _canonical_flame(layer, beta)
    verts = np.asarray(frame.to_model(verts_m), dtype=np.float64)
    faces = np.asarray(head_model.faces, dtype=np.int64)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, samples, seed=seed)
    tree = cKDTree(np.vstack([pts, verts]))
    locator = surface_locator(verts, faces)
    colors = albedo_vertex_colors(verts_m, head_model).astype(np.float64)
    normals = vertex_normals(verts, faces).astype(np.float64)
    weights = np.asarray(head_model.weights, dtype=np.float64)
    expr = np.asarray(head_model.shapedirs[:, :, N_IDENTITY_TOTAL : N_IDENTITY_TOTAL + 50], np.float64) * frame.scale
    pose = np.transpose(np.asarray(head_model.posedirs, dtype=np.float64), (0, 2, 1)) * frame.scale

    def signed_distance(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        dist, _ = tree.query(p, distance_upper_bound=cap, workers=-1)  # far queries are slow; clamp
        dist = np.minimum(dist, cap)
        inside = igl.fast_winding_number(verts, faces, p) > 0.5
        return np.where(inside, dist, -dist)

    if lattice is None:

        def occupancy(points: np.ndarray) -> np.ndarray:
            return (signed_distance(points) * slope).astype(np.float32)

    else:
        from scipy import ndimage

        lo, hi = verts.min(axis=0), verts.max(axis=0)
        side = float(np.max(hi - lo)) * 1.5
        origin = 0.5 * (lo + hi) - 0.5 * side
        step = side / (lattice - 1)
        axis = np.arange(lattice) * step
        nodes = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3) + origin
        sdf = np.concatenate([signed_distance(c) for c in np.array_split(nodes, max(1, len(nodes) // 131_072))])
        sdf = sdf.reshape((lattice,) * 3)

        def occupancy(points: np.ndarray) -> np.ndarray:
            coords = ((np.asarray(points, dtype=np.float64) - origin) / step).T
            return (ndimage.map_coordinates(sdf, coords, order=1, mode="nearest") * slope).astype(np.float32)

    def at(points: np.ndarray, values: np.ndarray) -> np.ndarray:
        hits = locate(locator, np.asarray(points, dtype=np.float64))
        return interpolate(values.reshape(values.shape[0], -1), faces, hits.face, hits.bary)

    def surface(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        both = at(points, np.concatenate([colors, normals], axis=1))
        n = both[:, 3:]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        return np.clip(both[:, :3], 0.0, 1.0).astype(np.float32), n.astype(np.float32)

    vertex_tree = cKDTree(verts)

    def bases(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        _, vid = vertex_tree.query(np.asarray(points, dtype=np.float64), workers=-1)
        return weights[vid].astype(np.float32), expr[vid].astype(np.float32), pose[vid].astype(np.float32)

    return AvatarFields(
        occupancy=occupancy,
        color=lambda p: surface(p)[0],
        normal=lambda p: surface(p)[1],
        bases=bases,
        surface=surface,
        frame=frame,
        flame_vertices=verts,
        joints=np.asarray(rest_joints_m, dtype=np.float64),
        betas=beta,
        anchors={
            EYES[0]: np.asarray(frame.to_model(posed_joints_m[LEFT_EYE_JOINT]), np.float64),
            EYES[1]: np.asarray(frame.to_model(posed_joints_m[RIGHT_EYE_JOINT]), np.float64),
        },
    )
