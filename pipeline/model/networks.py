"""GANHead's implicit MLPs: the shared block and the five fields G, N, T, D, C.

Everything here follows docs/model.md §2.1-2.7. Points are in the model
frame (FLAME ×6 about the template's centre, see `pipeline.model.deformer.ModelFrame`); G, N, T
and C take **neutral** canonical points x_n (β removed by D), D takes canonical-with-β points x_c.
Point tensors are ``(..., 3)``; conditions are ``(..., c)`` tensors that broadcast against the
points' leading shape, so a per-subject code can be passed as ``(B, 1, c)`` without repeating it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from pipeline.model.presets import (
    BASES_HEAD_DIM,
    N_BETAS,
    N_EXPRESSION,
    N_JOINTS,
    POSE_FEATURE_DIM,
    THETA_COND_DIM,
    MLPSpec,
)


def positional_encoding(x: torch.Tensor, multires: int) -> torch.Tensor:
    """NeRF encoding ``[x, sin(2^0 x), cos(2^0 x), …, sin(2^(m-1) x), cos(2^(m-1) x)]``.

    Args:
        x: (..., 3) points, any frame and dtype.
        multires: number of log-spaced frequencies; 0 returns ``x``.

    Returns:
        (..., 3 + 6·multires) tensor of ``x``'s dtype.
    """
    parts = [x]
    for k in range(multires):
        freq = 2.0**k
        parts.append(torch.sin(freq * x))
        parts.append(torch.cos(freq * x))
    return torch.cat(parts, dim=-1)


class NormedLinear(nn.Module):
    """A linear layer with weight normalisation: ``W = g · v / ‖v‖`` (row-wise).

    Parameters ``v`` (out, in), ``g`` (out,), ``bias`` (out,). `weight` is the effective matrix.
    """

    def __init__(self, d_in: int, d_out: int) -> None:
        super().__init__()
        base = nn.Linear(d_in, d_out)  # PyTorch's default init, then g = ‖v‖ so W = v at start
        self.v = nn.Parameter(base.weight.detach().clone())
        self.g = nn.Parameter(base.weight.detach().norm(dim=1))
        self.bias = nn.Parameter(base.bias.detach().clone())

    @property
    def in_features(self) -> int:
        return int(self.v.shape[1])

    @property
    def out_features(self) -> int:
        return int(self.v.shape[0])

    @property
    def weight(self) -> torch.Tensor:
        """(out, in) effective weight."""
        return self.v * (self.g / self.v.norm(dim=1).clamp_min(1e-12))[:, None]

    @torch.no_grad()
    def set_weight(self, weight: torch.Tensor, bias: torch.Tensor) -> None:
        """Initialise so that the effective weight equals ``weight`` (g = ‖weight‖ row-wise)."""
        self.v.copy_(weight)
        self.g.copy_(weight.norm(dim=1))
        self.bias.copy_(bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.linear(x, self.weight, self.bias)


def _make_linear(d_in: int, d_out: int, weight_norm: bool) -> nn.Module:
    return NormedLinear(d_in, d_out) if weight_norm else nn.Linear(d_in, d_out)


def _set_linear(layer: nn.Module, weight: torch.Tensor, bias: torch.Tensor) -> None:
    if isinstance(layer, NormedLinear):
        layer.set_weight(weight, bias)
    else:
        with torch.no_grad():
            layer.weight.copy_(weight)
            layer.bias.copy_(bias)


@dataclass
class MLPOutput:
    """Result of `ImplicitMLP.forward`.

    Attributes:
        out: (..., d_out) raw output of the last layer (no output activation).
        feature: (..., F) activation of hidden layer ``spec.feature_index``.
    """

    out: torch.Tensor
    feature: torch.Tensor


class ImplicitMLP(nn.Module):
    """The reference's ``ImplicitNetwork``: PE, conditioning by concatenation at l0, skips.

    Layer sizes are ``[PE_dim + Σ cond_dims] + [width] * depth + [d_out]``; a layer in
    ``skip_in`` takes ``cat(h, PE(x)) / sqrt(2)`` and the layer before it outputs
    ``width - PE_dim``. Every hidden layer is followed by the activation; the last is linear.
    The conditions are concatenated in the order of ``cond_dims`` (the reference's order is
    thetas, betas, latent, feat); the first layer applies its column blocks to each condition
    separately, which equals the concatenation but lets per-subject conditions broadcast.
    """

    def __init__(self, spec: MLPSpec, d_out: int, cond_dims: Sequence[int] = ()) -> None:
        super().__init__()
        self.spec = spec
        self.d_out = d_out
        self.cond_dims = tuple(int(c) for c in cond_dims)
        pe = spec.pe_dim
        ins, outs = [], []
        for layer in range(spec.depth + 1):
            if layer == 0:
                d_in = pe + sum(self.cond_dims)
            else:
                d_in = outs[-1] + (pe if layer in spec.skip_in else 0)
            if layer == spec.depth:
                d_o = d_out
            else:
                d_o = spec.width - pe if (layer + 1) in spec.skip_in else spec.width
            ins.append(d_in)
            outs.append(d_o)
        self.layers = nn.ModuleList(_make_linear(i, o, spec.weight_norm) for i, o in zip(ins, outs, strict=True))
        if spec.geometric_init:
            self._geometric_init()

    @property
    def layer_sizes(self) -> list[tuple[int, int]]:
        """(in, out) of every linear layer, l = 0..depth."""
        return [(int(lin.weight.shape[1]), int(lin.weight.shape[0])) for lin in self.layers]

    @property
    def feature_dim(self) -> int:
        """Width of the returned feature."""
        return self.layer_sizes[self.spec.feature_index][1]

    @torch.no_grad()
    def _geometric_init(self) -> None:
        """IDR/SAL init, sign as in GANHead: the output starts ≈ 1 − ‖x‖ (positive inside)."""
        spec, pe = self.spec, self.spec.pe_dim
        for index, layer in enumerate(self.layers):
            d_out, d_in = layer.weight.shape
            if index == spec.depth:
                weight = torch.randn(d_out, d_in) * 1e-4 - math.sqrt(math.pi) / math.sqrt(d_in)
                bias = torch.full((d_out,), float(spec.init_bias))
                if spec.multires > 0 and index in spec.skip_in:
                    # G's last layer is its skip layer: zero the re-injected sin/cos columns as IDR
                    # does at skips, else the cos(0) = 1 columns shift the start logit by ≈ −0.9.
                    weight[:, d_in - (pe - 3) :] = 0.0
            else:
                weight = torch.randn(d_out, d_in) * (math.sqrt(2.0) / math.sqrt(d_out))
                bias = torch.zeros(d_out)
                if spec.multires > 0 and index == 0:
                    weight[:, 3:pe] = 0.0  # only xyz and the condition columns start non-zero
                elif spec.multires > 0 and index in spec.skip_in:
                    weight[:, d_in - (pe - 3) :] = 0.0  # the re-injected sin/cos columns
            _set_linear(layer, weight.to(layer.weight.dtype), bias.to(layer.weight.dtype))

    def _activation(self, h: torch.Tensor) -> torch.Tensor:
        if self.spec.activation == "softplus":
            return F.softplus(h, beta=self.spec.softplus_beta)
        if self.spec.activation == "relu":
            return F.relu(h)
        return F.silu(h)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """(..., 3) points → (..., PE_dim) encoding."""
        return positional_encoding(x, self.spec.multires)

    def condition(self, conds: Sequence[torch.Tensor]) -> torch.Tensor:
        """The first layer's contribution of the conditions (no bias).

        Args:
            conds: one tensor per entry of ``cond_dims``, each (..., c_k), mutually broadcastable.

        Returns:
            (..., width) tensor to pass as ``cond_term`` (e.g. once per subject, then gathered).
        """
        if len(conds) != len(self.cond_dims):
            raise ValueError(f"expected {len(self.cond_dims)} conditions of widths {self.cond_dims}, got {len(conds)}")
        weight = self.layers[0].weight
        start = self.spec.pe_dim
        total: torch.Tensor | None = None
        for cond, width in zip(conds, self.cond_dims, strict=True):
            if cond.shape[-1] != width:
                raise ValueError(f"condition of width {cond.shape[-1]}, expected {width}")
            term = F.linear(cond, weight[:, start : start + width])
            total = term if total is None else total + term
            start += width
        assert total is not None
        return total

    def forward(
        self, x: torch.Tensor, conds: Sequence[torch.Tensor] = (), cond_term: torch.Tensor | None = None
    ) -> MLPOutput:
        """Evaluate the field.

        Args:
            x: (..., 3) points.
            conds: the conditions (see `condition`), ignored when ``cond_term`` is given.
            cond_term: (..., width) precomputed `condition` output, broadcastable against ``x``.

        Returns:
            `MLPOutput` with ``out`` (..., d_out) and ``feature`` (..., F).
        """
        pe = self.embed(x)
        first = self.layers[0]
        h = F.linear(pe, first.weight[:, : self.spec.pe_dim], first.bias)
        if self.cond_dims:
            h = h + (cond_term if cond_term is not None else self.condition(conds))
        feature = h
        for index in range(1, self.spec.depth + 1):
            h = self._activation(h)
            if index - 1 == self.spec.feature_index:
                feature = h
            if index in self.spec.skip_in:
                h = torch.cat([h, pe], dim=-1) / math.sqrt(2.0)
            h = self.layers[index](h)
        return MLPOutput(out=h, feature=feature)


class OccupancyNetwork(nn.Module):
    """G's MLP: (x_n, volume feature) → occupancy logit (iso-level 0, positive inside) and f_s."""

    def __init__(self, spec: MLPSpec, volume_channels: int) -> None:
        super().__init__()
        self.mlp = ImplicitMLP(spec, 1, cond_dims=(volume_channels,))

    @property
    def feature_dim(self) -> int:
        return self.mlp.feature_dim

    def forward(self, x_n: torch.Tensor, volume_feature: torch.Tensor) -> MLPOutput:
        """G's MLP at neutral points.

        Args:
            x_n: (..., 3) float neutral canonical points, model frame.
            volume_feature: (..., C) float feature volume sampled at ``x_n``.

        Returns:
            `MLPOutput`: ``out`` (..., 1) logit and ``feature`` (..., F_s) (229-d in the paper).
        """
        return self.mlp(x_n, (volume_feature,))


class NormalNetwork(nn.Module):
    """N: (x_n, z_detail, f_s) → raw normal (..., 3) and f_n (the last hidden activation)."""

    def __init__(self, spec: MLPSpec, dim_detail: int, shape_feature_dim: int) -> None:
        super().__init__()
        self.mlp = ImplicitMLP(spec, 3, cond_dims=(dim_detail, shape_feature_dim))

    @property
    def feature_dim(self) -> int:
        return self.mlp.feature_dim

    def forward(self, x_n: torch.Tensor, z_detail: torch.Tensor, shape_feature: torch.Tensor) -> MLPOutput:
        """N at neutral points.

        Args:
            x_n: (..., 3) float neutral canonical points, model frame.
            z_detail: (..., n_d) float detail code, broadcastable (e.g. (B, 1, n_d)).
            shape_feature: (..., F_s) float G feature at ``x_n``.

        Returns:
            `MLPOutput`: ``out`` (..., 3) raw (unnormalised) normal and ``feature`` (..., F_n).
        """
        return self.mlp(x_n, (z_detail, shape_feature))


class ColorNetwork(nn.Module):
    """T: (x_n, z_color ⊕ θ ⊕ ψ, f_s ⊕ f_n) → raw RGB (..., 3), nominally in [−1, 1].

    The latent at l0 is ``n_c + 65`` wide (the upstream config's 129 only fits n_c = 64).
    """

    def __init__(self, spec: MLPSpec, dim_color: int, shape_feature_dim: int, normal_feature_dim: int) -> None:
        super().__init__()
        self.mlp = ImplicitMLP(spec, 3, cond_dims=(dim_color, THETA_COND_DIM, shape_feature_dim, normal_feature_dim))

    def forward(
        self,
        x_n: torch.Tensor,
        z_color: torch.Tensor,
        thetas: torch.Tensor,
        shape_feature: torch.Tensor,
        normal_feature: torch.Tensor,
    ) -> torch.Tensor:
        """T at neutral points; all arguments broadcast against each other.

        Args:
            x_n: (..., 3) float neutral canonical points, model frame.
            z_color: (..., n_c) float colour code.
            thetas: (..., 65) float θ (15, axis-angle radians) ⊕ ψ (50).
            shape_feature: (..., F_s) float G feature.
            normal_feature: (..., F_n) float N feature.

        Returns:
            (..., 3) float RGB, no output activation.
        """
        return self.mlp(x_n, (z_color, thetas, shape_feature, normal_feature)).out


class DeshapeNetwork(nn.Module):
    """D: the shape-removing residual, x_n = x_c + D(x_c, β) (β raw, 100-d)."""

    def __init__(self, spec: MLPSpec) -> None:
        super().__init__()
        self.mlp = ImplicitMLP(spec, 3, cond_dims=(N_BETAS,))

    def condition(self, betas: torch.Tensor) -> torch.Tensor:
        """(..., 100) β → (..., width) first-layer term, to compute once per subject."""
        return self.mlp.condition((betas,))

    def forward(
        self, x_c: torch.Tensor, betas: torch.Tensor | None = None, cond_term: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Map canonical-with-β points to neutral points.

        Args:
            x_c: (..., 3) canonical-with-β points, model frame.
            betas: (..., 100) β broadcastable against ``x_c`` (e.g. (B, 1, 100)).
            cond_term: (..., width) precomputed `condition`, instead of ``betas``.

        Returns:
            (..., 3) neutral points x_n.
        """
        if cond_term is None:
            if betas is None:
                raise ValueError("DeshapeNetwork needs betas or cond_term")
            cond_term = self.condition(betas)
        return x_c + self.mlp(x_c, cond_term=cond_term).out


@dataclass
class Bases:
    """Per-point deformation bases predicted by C at neutral points.

    Attributes:
        weights: (..., 5) LBS weights, softmax, rows sum to 1.
        pose_dirs: (..., 36, 3) pose-corrective bases P, model-frame units per pose-feature unit.
        expr_dirs: (..., 3, 50) expression bases E, model-frame units per ψ unit.
    """

    weights: torch.Tensor
    pose_dirs: torch.Tensor
    expr_dirs: torch.Tensor


class BasesNetwork(nn.Module):
    """C: x_n → W (softmax of ``soft_blend`` · logits), P (36×3) and E (3×50).

    The bases head is a plain (no weight norm) linear layer on the activation of hidden layer
    ``spec.feature_layer`` (l2 in the paper), initialised to zero, so P = E = 0 at start.
    """

    def __init__(self, spec: MLPSpec, soft_blend: float = 20.0) -> None:
        super().__init__()
        self.mlp = ImplicitMLP(spec, N_JOINTS)
        self.soft_blend = float(soft_blend)
        self.head = nn.Linear(self.mlp.feature_dim, BASES_HEAD_DIM)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, x_n: torch.Tensor) -> Bases:
        """C at neutral points.

        Args:
            x_n: (..., 3) float neutral canonical points, model frame.

        Returns:
            `Bases` with W (..., 5), P (..., 36, 3), E (..., 3, 50).
        """
        result = self.mlp(x_n)
        weights = torch.softmax(self.soft_blend * result.out, dim=-1)
        head = self.head(result.feature)
        lead = head.shape[:-1]
        n_pose = POSE_FEATURE_DIM * 3
        pose_dirs = head[..., :n_pose].reshape(*lead, POSE_FEATURE_DIM, 3)
        expr_dirs = head[..., n_pose:].reshape(*lead, 3, N_EXPRESSION)
        return Bases(weights=weights, pose_dirs=pose_dirs, expr_dirs=expr_dirs)
