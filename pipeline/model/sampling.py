"""New avatars from a trained GANHead: per-dimension Gaussian codes and code interpolation.

Sampling follows docs/model.md §5.5: a Gaussian per code dimension, fitted to
the trained embedding table (mean and population std over its rows), scaled by a diversity /
truncation factor ``t``: ``z = mean + t · std · ε``. Unlike upstream (docs/model.md §9.2), each table
(z_shape, z_detail, z_color) gets its own draw ``ε``, so colour is independent of detail.

Determinism: avatar ``i`` of a batch with seed ``S`` draws from a CPU generator seeded by
``SeedSequence([S, i])``, so its codes depend only on (S, i) and the statistics, not on how many
avatars are sampled or on the device. Interpolation is a plain lerp between two codes
(gDNA's intended mode), endpoints included.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.errors import UserError
from pipeline.model.ganhead import GANHead, LatentCodes

TABLES = ("z_shape", "z_detail", "z_color")


@dataclass(frozen=True)
class CodeStatistics:
    """Per-dimension mean and std of each trained code table.

    Attributes:
        mean: table name → (n,) float32 mean over the table's rows.
        std: table name → (n,) float32 population std over the rows.
        count: rows the statistics were computed from.
    """

    mean: dict[str, torch.Tensor]
    std: dict[str, torch.Tensor]
    count: int

    @classmethod
    def from_model(cls, model: GANHead) -> CodeStatistics:
        """Statistics of ``model``'s three embedding tables (all rows)."""
        mean, std = {}, {}
        for name in TABLES:
            weight = getattr(model, name).weight.detach().to("cpu", torch.float32)
            mean[name] = weight.mean(dim=0)
            std[name] = weight.std(dim=0, correction=0)
        return cls(mean=mean, std=std, count=model.n_codes)

    def as_tensors(self) -> dict[str, torch.Tensor]:
        """``{"<table>/mean", "<table>/std", "count"}`` for a checkpoint."""
        out = {}
        for name in TABLES:
            out[f"{name}/mean"] = self.mean[name]
            out[f"{name}/std"] = self.std[name]
        out["count"] = torch.tensor([self.count], dtype=torch.int64)
        return out

    @classmethod
    def from_tensors(cls, tensors: dict[str, torch.Tensor]) -> CodeStatistics:
        """Inverse of `as_tensors`.

        Raises:
            KeyError: a table's mean or std is missing.
        """
        mean = {name: tensors[f"{name}/mean"].to(torch.float32) for name in TABLES}
        std = {name: tensors[f"{name}/std"].to(torch.float32) for name in TABLES}
        count = int(tensors["count"].reshape(-1)[0]) if "count" in tensors else 0
        return cls(mean=mean, std=std, count=count)

    def dims(self) -> tuple[int, int, int]:
        """(n_s, n_d, n_c)."""
        return tuple(int(self.mean[name].shape[0]) for name in TABLES)  # type: ignore[return-value]


def avatar_generator(seed: int, index: int) -> torch.Generator:
    """The CPU generator of avatar ``index`` of a batch sampled with ``seed``."""
    if seed < 0 or index < 0:
        raise UserError(f"seed {seed} and index {index} must be ≥ 0")
    state = np.random.SeedSequence([int(seed), int(index)]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed((int(state[0]) | (int(state[1]) << 32)) & ((1 << 63) - 1))


def sample_codes(stats: CodeStatistics, seed: int, count: int, truncation: float = 1.0, start: int = 0) -> LatentCodes:
    """Draw ``count`` avatars' codes (avatars ``start .. start + count − 1`` of seed ``seed``).

    Args:
        stats: the trained codes' statistics.
        seed: batch seed (≥ 0).
        count: number of avatars B.
        truncation: diversity factor t ≥ 0 on the std (1 = the fitted Gaussian, 0 = the mean).
        start: index of the first avatar.

    Returns:
        `LatentCodes` with (B, n_s), (B, n_d), (B, n_c) float32 CPU tensors.

    Raises:
        UserError: negative truncation, seed or count.
    """
    if truncation < 0:
        raise UserError(f"--truncation {truncation}: expected ≥ 0")
    if count < 0:
        raise UserError(f"--count {count}: expected ≥ 0")
    rows: dict[str, list[torch.Tensor]] = {name: [] for name in TABLES}
    for i in range(start, start + count):
        gen = avatar_generator(seed, i)
        for name in TABLES:  # one independent draw per table, in this fixed order
            eps = torch.randn(stats.mean[name].shape[0], generator=gen, dtype=torch.float64).to(torch.float32)
            rows[name].append(stats.mean[name] + truncation * stats.std[name] * eps)
    dims = stats.dims()
    stacked = [
        torch.stack(rows[name]) if rows[name] else torch.zeros(0, d) for name, d in zip(TABLES, dims, strict=True)
    ]
    return LatentCodes(*stacked)


def mean_codes(stats: CodeStatistics) -> LatentCodes:
    """(1, n) mean codes: the "average" avatar."""
    return LatentCodes(*(stats.mean[name][None].clone() for name in TABLES))


def training_codes(model: GANHead, index: int) -> LatentCodes:
    """(1, n) codes of training row ``index``."""
    if not 0 <= index < model.n_codes:
        raise UserError(f"code index {index}: expected 0..{model.n_codes - 1}")
    with torch.no_grad():
        return LatentCodes(*(getattr(model, name).weight[index][None].detach().cpu().clone() for name in TABLES))


def resolve_code(
    spec: str, model: GANHead, stats: CodeStatistics, scan_ids: Sequence[str], truncation: float = 1.0
) -> LatentCodes:
    """The codes named by an ``--interpolate`` endpoint.

    Args:
        spec: a training scan id; ``#<row>`` for a code-table row; ``seed:<S>`` for avatar 0
            sampled with seed S; or ``mean``.
        model: the trained model (its code tables).
        stats: statistics for ``seed:`` specs.
        scan_ids: the scan id of each row.
        truncation: for ``seed:`` specs.

    Returns:
        (1, n) `LatentCodes`.

    Raises:
        UserError: an unknown scan id or a malformed spec.
    """
    if spec == "mean":
        return mean_codes(stats)
    if spec.startswith("seed:"):
        try:
            seed = int(spec[5:])
        except ValueError:
            raise UserError(f"--interpolate {spec!r}: expected seed:<integer>") from None
        return sample_codes(stats, seed, 1, truncation)
    if spec.startswith("#"):
        try:
            row = int(spec[1:])
        except ValueError:
            raise UserError(f"--interpolate {spec!r}: expected #<code row>") from None
        return training_codes(model, row)
    if spec in scan_ids:
        return training_codes(model, list(scan_ids).index(spec))
    shown = ", ".join(list(scan_ids)[:5]) + (" …" if len(scan_ids) > 5 else "")
    raise UserError(
        f"--interpolate {spec!r}: not a training scan id of the checkpoint ({shown or 'none recorded'}); "
        "use a scan id, #<row>, seed:<S> or mean"
    )


def interpolate_codes(a: LatentCodes, b: LatentCodes, steps: int) -> LatentCodes:
    """Linear interpolation ``(1 − w) a + w b`` at ``steps`` evenly spaced w in [0, 1].

    Args:
        a: (1, n) codes at w = 0.
        b: (1, n) codes at w = 1.
        steps: number of codes K ≥ 2 (endpoints included).

    Returns:
        (K, n) `LatentCodes`.
    """
    if steps < 2:
        raise UserError(f"--steps {steps}: expected ≥ 2 (both endpoints are included)")
    w = torch.linspace(0.0, 1.0, steps, dtype=torch.float32)[:, None]
    return LatentCodes(
        *((1 - w) * getattr(a, name) + w * getattr(b, name) for name in ("z_shape", "z_detail", "z_color"))
    )


def select(codes: LatentCodes, index: int) -> LatentCodes:
    """(1, n) codes of avatar ``index`` of a batch."""
    return LatentCodes(
        codes.z_shape[index : index + 1], codes.z_detail[index : index + 1], codes.z_color[index : index + 1]
    )
