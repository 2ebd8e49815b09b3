"""Inference-only forms of GANHead's MLPs: weights folded once, layers fused, row blocks sized for the cache.

`ImplicitMLP.forward` recomputes every weight-normalised matrix, concatenates the positional
encoding piece by piece, adds the per-subject conditions as separate matrix products and copies
``cat(h, PE(x))`` at skips, on whatever number of rows it is given. For a frozen network queried
millions of times (extraction, baking, rigging) `FoldedMLP` does that work once:

- the effective weights ``g · v / ‖v‖`` are computed once and stored transposed and contiguous;
- per-subject conditions (a code, β, θ ⊕ ψ) are folded into the first layer's bias;
- the positional encoding is one ``sin`` and one ``cos`` over all frequencies, the first layer's
  columns permuted to match, so no re-ordering of the data is needed;
- a skip layer's ``W · cat(h, PE) / √2`` is two fused multiply-adds on split, pre-scaled
  weights; activations run in place; every layer is a single ``addmm`` (bias fused).

The result equals the module's own forward up to float rounding (tests compare them). Points are
(N, 3) in the network's frame (model frame, `pipeline.model.deformer.ModelFrame`); per-point
conditions are (N, c) rows in the order of ``cond_dims``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from pipeline.model.networks import ImplicitMLP

ROWS = 8192  # points per network call: a 128-wide layer's activations stay in the cache


@dataclass
class FoldedOutput:
    """`FoldedMLP` result: ``out`` (N, d_out) of the last layer, ``feature`` (N, F) of the feature layer."""

    out: torch.Tensor
    feature: torch.Tensor


class FoldedMLP:
    """An `ImplicitMLP` frozen for inference (see the module docstring).

    Args:
        mlp: the network (its current weights are copied; later changes are not seen).
        constants: one entry per condition of ``mlp.cond_dims``: a (c,) or (1, c) tensor that is
            the same for every point (folded into the bias), or None for a per-point condition
            passed to `__call__`.
    """

    @torch.no_grad()
    def __init__(self, mlp: ImplicitMLP, constants: Sequence[torch.Tensor | None] = ()) -> None:
        spec = mlp.spec
        if len(constants) != len(mlp.cond_dims):
            raise ValueError(f"expected {len(mlp.cond_dims)} condition slots, got {len(constants)}")
        self.spec = spec
        self.activation = spec.activation
        self.softplus_beta = float(spec.softplus_beta)
        self.depth = spec.depth
        self.feature_index = spec.feature_index
        self.skips = set(spec.skip_in)
        m = spec.multires
        self.freqs = torch.tensor([2.0**k for k in range(m)], dtype=torch.float32) if m else None
        weights = [layer.weight.detach().clone() for layer in mlp.layers]
        biases = [layer.bias.detach().clone() for layer in mlp.layers]
        pe = spec.pe_dim
        # PE as computed here: [x, sin(f_k x_d) for k, d; cos(f_k x_d) for k, d]; its column j is the
        # reference's column perm[j] (reference order: x, then sin(f_0 x), cos(f_0 x), sin(f_1 x), ...).
        perm = list(range(3))
        perm += [3 + 6 * k + d for k in range(m) for d in range(3)]
        perm += [6 + 6 * k + d for k in range(m) for d in range(3)]
        self.perm = perm
        first, bias0 = weights[0], biases[0]
        start = pe
        self.point_conds: list[torch.Tensor] = []  # transposed blocks of per-point conditions
        for const, width in zip(constants, mlp.cond_dims, strict=True):
            block = first[:, start : start + width]
            if const is None:
                self.point_conds.append(block.t().contiguous())
            else:
                c = torch.as_tensor(const, dtype=block.dtype).reshape(-1)
                if c.shape[0] != width:
                    raise ValueError(f"constant condition of width {c.shape[0]}, expected {width}")
                bias0 = bias0 + block @ c
            start += width
        self.w0 = first[:, :pe][:, perm].t().contiguous()
        self.b0 = bias0.contiguous()
        self.layers: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]] = []
        for index in range(1, spec.depth + 1):
            w, b = weights[index], biases[index]
            if index in self.skips:  # W · cat(h, PE) / √2 = (W_h / √2) h + (W_pe / √2) PE
                d_h = w.shape[1] - pe
                scale = 1.0 / math.sqrt(2.0)
                w_h = (w[:, :d_h] * scale).t().contiguous()
                w_pe = (w[:, d_h:][:, perm] * scale).t().contiguous()
                self.layers.append((w_h, b.contiguous(), w_pe))
            else:
                self.layers.append((w.t().contiguous(), b.contiguous(), None))

    @property
    def flops_per_point(self) -> int:
        """Multiply-adds × 2 of the matrix products per point (what a matmul-bound rate is measured in)."""
        mats = [self.w0, *self.point_conds]
        for w, _, w_pe in self.layers:
            mats.append(w)
            if w_pe is not None:
                mats.append(w_pe)
        return 2 * sum(int(m.numel()) for m in mats)

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3) points → (N, PE_dim) encoding in this module's column order."""
        if self.freqs is None:
            return x
        scaled = (x[:, None, :] * self.freqs[:, None]).reshape(x.shape[0], -1)
        return torch.cat([x, torch.sin(scaled), torch.cos(scaled)], dim=1)

    def _act(self, h: torch.Tensor) -> torch.Tensor:
        if self.activation == "relu":
            return h.relu_()
        if self.activation == "silu":
            return F.silu(h, inplace=True)
        return F.softplus(h, beta=self.softplus_beta)

    def __call__(self, x: torch.Tensor, conds: Sequence[torch.Tensor] = ()) -> FoldedOutput:
        """Evaluate at (N, 3) points with the per-point conditions (N, c_k), in ``cond_dims`` order."""
        if len(conds) != len(self.point_conds):
            raise ValueError(f"expected {len(self.point_conds)} per-point conditions, got {len(conds)}")
        pe = self.embed(x)
        h = torch.addmm(self.b0, pe, self.w0)
        for cond, w in zip(conds, self.point_conds, strict=True):
            h.addmm_(cond, w)
        feature = h
        for index, (w, b, w_pe) in enumerate(self.layers, start=1):
            h = self._act(h)
            if index - 1 == self.feature_index:
                feature = h
            nxt = torch.addmm(b, h, w)
            if w_pe is not None:
                nxt.addmm_(pe, w_pe)
            h = nxt
        return FoldedOutput(out=h, feature=feature)


class FoldedLinear:
    """An ``nn.Linear`` (or weight-normalised linear) with its weight stored transposed: ``x @ Wᵀ + b``."""

    @torch.no_grad()
    def __init__(self, layer: torch.nn.Module) -> None:
        self.w = layer.weight.detach().clone().t().contiguous()
        self.b = layer.bias.detach().clone().contiguous()

    @property
    def flops_per_point(self) -> int:
        """2 × the weight's size."""
        return 2 * int(self.w.numel())

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.addmm(self.b, x, self.w)
