"""DCC-safe blendshape weights: split each signed FLAME shape into ``_pos`` and ``_neg`` shapes.

Blender, FBX and many engines clamp blendshape weights to [0, 1], while FLAME's expression
coefficients ψ and pose features (R − I) are signed. In ``split`` mode every shape of the
signed sets (``expression``, ``pose``) becomes two shapes:

- ``<name>_pos``: offsets ``s⁺ · d``, weight ``max(c, 0) / s⁺``;
- ``<name>_neg``: offsets ``−s⁻ · d``, weight ``max(−c, 0) / s⁻``;

where ``d`` is the source offset per unit coefficient ``c``. The per-shape **scale** is the
signed source coefficient that weight 1 of the shape stands for (``+s⁺`` and ``−s⁻``; 1 for
unsplit shapes), so ``c = Σ weight · scale`` over a source's shapes in both modes; the USD
exporter stores it as ``ganhead:blendshapeScales``. ARKit shapes (weights already in [0, 1])
stay single. Pose scales are exactly the reach of FLAME's pose feature R − I: an off-diagonal
entry lies in [−1, 1] (scales 1 and 1), a diagonal entry ``cos``-like in [−2, 0], so its ``_pos``
half could never get a weight and is not written (scale 0 in `split_scales`); expression scales
cover the given range, the ARKit rig maps' reach and any known animation.

Pure numpy (no pxr), so the glTF exporter can use it too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from exporters.shape_sets import POSE_DIAGONAL
from pipeline.asset import BlendShape, RigMaps
from pipeline.asset_names import EXPRESSION_NAMES, POSE_NAMES

WEIGHT_MODES = ("split", "signed")
SIGNED_GROUPS = ("expression", "pose")
POSE_SCALE = 1.0  # |R_ij| <= 1 off the diagonal
POSE_DIAGONAL_SCALE = 2.0  # R_ii - 1 in [-2, 0]
DEFAULT_EXPRESSION_SCALE = 3.0
_UNREACHED = 1e-9  # a weight this small is float round-off, not reach


@dataclass(frozen=True)
class ExportShape:
    """One blendshape as written to the file.

    Attributes:
        name: target name in the file (``exp_03_pos``, ``jawOpen``, …).
        source: the AvatarAsset shape it comes from (``exp_03``).
        scale: the signed source coefficient that weight 1 of this shape represents.
        offsets: (K, 3) float32 metres, asset frame, the displacement at weight 1.
        point_indices: (K,) int32 indices into the LOD's points.
    """

    name: str
    source: str
    scale: float
    offsets: np.ndarray
    point_indices: np.ndarray


def _nice_ceiling(x: float) -> float:
    """Round up to 2 significant digits so scales read well in a DCC."""
    if x <= 0:
        return 0.0
    step = 10.0 ** (math.floor(math.log10(x)) - 1)
    return float(f"{math.ceil(x / step) * step:.10g}")


def split_scales(
    shapes: Sequence[BlendShape],
    rig_maps: RigMaps | None = None,
    animation_weights: Mapping[str, np.ndarray] | None = None,
    expression_scale: float = DEFAULT_EXPRESSION_SCALE,
) -> dict[str, tuple[float, float]]:
    """Positive and negative scale ``(s⁺, s⁻)`` for every signed shape.

    Args:
        shapes: the LOD's blendshapes; only ``expression`` and ``pose`` groups get scales.
        rig_maps: when given, each expression scale also covers the most ψ that ARKit weights
            in [0, 1] can reach through ``arkit_to_expression``.
        animation_weights: source name → (T,) signed weights of a known animation to cover.
        expression_scale: the least scale of an expression shape (|ψ| it covers by default).

    Returns:
        source name → (s⁺, s⁻), both ≥ 0; 0 marks a half that no weight in range can reach (the
        ``_pos`` half of a diagonal pose entry), which `export_shapes` leaves out.
    """
    reach_pos = np.zeros(len(EXPRESSION_NAMES))
    reach_neg = np.zeros(len(EXPRESSION_NAMES))
    if rig_maps is not None:
        m = np.asarray(rig_maps.arkit_to_expression, dtype=np.float64)
        reach_pos[: m.shape[1]] = np.clip(m, 0, None).sum(axis=0)
        reach_neg[: m.shape[1]] = np.clip(-m, 0, None).sum(axis=0)
    scales: dict[str, tuple[float, float]] = {}
    for shape in shapes:
        if shape.group not in SIGNED_GROUPS:
            continue
        if shape.group == "pose":
            diagonal = shape.name in POSE_NAMES and POSE_NAMES.index(shape.name) % 9 in POSE_DIAGONAL
            pos, neg = (0.0, POSE_DIAGONAL_SCALE) if diagonal else (POSE_SCALE, POSE_SCALE)
        else:
            pos = neg = float(expression_scale)
            if shape.name in EXPRESSION_NAMES:
                k = EXPRESSION_NAMES.index(shape.name)
                pos, neg = max(pos, reach_pos[k]), max(neg, reach_neg[k])
        if animation_weights is not None and shape.name in animation_weights:
            w = np.asarray(animation_weights[shape.name], dtype=np.float64)
            if w.size:
                top = float(w.max())
                pos = max(pos, top) if top > _UNREACHED else pos  # cos θ − 1 may round to +1e-16
                neg = max(neg, float(-w.min()))
        scales[shape.name] = (_nice_ceiling(pos), _nice_ceiling(neg))
    return scales


def export_shapes(
    shapes: Sequence[BlendShape], mode: str, scales: Mapping[str, tuple[float, float]] | None = None
) -> list[ExportShape]:
    """The shapes to write, in order: each signed shape as ``_pos``, ``_neg`` in split mode.

    Args:
        shapes: the LOD's blendshapes in export order.
        mode: ``split`` or ``signed``.
        scales: from `split_scales` (required in split mode for every signed shape).

    Returns:
        one ExportShape per written target.
    """
    if mode not in WEIGHT_MODES:
        raise ValueError(f"blendshape weight mode must be one of {WEIGHT_MODES}, got {mode!r}")
    out: list[ExportShape] = []
    for shape in shapes:
        offsets = np.asarray(shape.offsets, dtype=np.float32)
        indices = np.asarray(shape.point_indices, dtype=np.int32)
        if mode == "signed" or shape.group not in SIGNED_GROUPS:
            out.append(ExportShape(shape.name, shape.name, 1.0, offsets, indices))
            continue
        if scales is None or shape.name not in scales:
            raise ValueError(f"split mode needs a scale for blendshape {shape.name!r}")
        pos, neg = scales[shape.name]
        for suffix, scale in (("_pos", pos), ("_neg", -neg)):
            if scale == 0:
                continue  # a half no weight in range reaches
            scaled = (offsets.astype(np.float64) * scale + 0.0).astype(np.float32)  # + 0.0: no "-0" in files
            out.append(ExportShape(f"{shape.name}{suffix}", shape.name, float(scale), scaled, indices))
    return out


def split_weights(
    source_weights: Mapping[str, np.ndarray], names: Sequence[str], sources: Sequence[str], scales: Sequence[float]
) -> np.ndarray:
    """File weights of the written shapes from signed source coefficients.

    Args:
        source_weights: source name (``exp_03``, ``pose_12``) → (T,) signed coefficients.
        names: written shape names (``exp_03_pos``, …), as from `export_shapes`.
        sources: the source name of each written shape.
        scales: the scale of each written shape (`ExportShape.scale`).

    Returns:
        (T, len(names)) float64 weights: ``c / scale`` clamped at 0 for ``_pos``/``_neg``
        shapes, ``c / scale`` for single shapes, 0 where the source is not animated.
    """
    lengths = {np.asarray(v).shape[0] for v in source_weights.values()}
    n_frames = lengths.pop() if lengths else 0
    out = np.zeros((n_frames, len(names)))
    for i, (name, src, scale) in enumerate(zip(names, sources, scales, strict=True)):
        if src not in source_weights:
            continue
        w = np.asarray(source_weights[src], dtype=np.float64) / scale
        is_split = name != src and (name.endswith("_pos") or name.endswith("_neg"))
        out[:, i] = np.clip(w, 0.0, None) if is_split else w
    return out


def source_of(name: str, mode: str) -> str:
    """The source shape name of a written target name (``exp_03_neg`` → ``exp_03`` in split mode)."""
    if mode == "split" and (name.endswith("_pos") or name.endswith("_neg")):
        return name[:-4]
    return name
