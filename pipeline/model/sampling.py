"""New avatars from a trained GANHead: codes drawn from the trained code tables, and interpolation.

Two samplers (docs/model.md §5.5), both deterministic in (batch seed S, avatar index i) alone:

- ``mixture`` (the default): a kernel density over the trained codes. Avatar i starts from an
  *anchor* row of each table and adds Gaussian noise of ``t · KERNEL_WIDTH · std`` per dimension:
  ``z = row + t · h · std · ε``. The shape anchor (z_shape, z_detail) and the colour anchor (z_color)
  are picked separately, each by a farthest-point order over the table's whitened rows that starts at
  a row chosen by S; avatar i takes the order's entry ``i mod N``. A crowd of N avatars therefore
  covers the trained codes (every hair family, every skin tone of the data) before any anchor
  repeats, and colour stays independent of shape.
- ``gaussian``: the paper's sampler, a Gaussian per code dimension fitted to the tables (mean and
  population std over their rows): ``z = mean + t · std · ε``. In the code dimensions of a small
  model this draws near the mean, so most samples share the commonest hairstyle.

``t`` is the diversity / truncation factor. Unlike upstream (docs/model.md §9.2), each table
(z_shape, z_detail, z_color) gets its own draw ``ε``, so colour is independent of detail. Avatar
i of seed S draws ε from a CPU generator seeded by ``SeedSequence([S, i])``, so its codes depend
only on (S, i) and the tables, not on how many avatars are sampled, on the device or on the command
(``ganhead run``, ``ganhead sample`` and ``ganhead eval generate`` give the same avatar). Its
identity β (`sample_betas`) is drawn from (S, i) too. Interpolation is a plain lerp between two
codes (gDNA's intended mode), endpoints included.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.errors import UserError
from pipeline.model.ganhead import GANHead, LatentCodes
from pipeline.model.samplers import DEFAULT_SAMPLER, SAMPLERS

TABLES = ("z_shape", "z_detail", "z_color")
KERNEL_WIDTH = 0.5  # h: the mixture's noise, as a fraction of each dimension's std over the rows
ANCHOR_STREAM = 0x51A7  # salt of the generator that picks the first anchor of a seed's order
BETAS_CLIP = 2.5  # |ε| bound of the β draw (as `pipeline.data.synth.params`)
BETAS_STREAM = 2  # the β generator is numpy's default_rng([S, i, BETAS_STREAM])


@dataclass(frozen=True)
class CodeStatistics:
    """Per-dimension mean and std of each trained code table.

    Attributes:
        mean: table name → (n,) float32 mean over the table's rows.
        std: table name → (n,) float32 population std over the rows.
        count: rows the statistics were computed from.
        rows: table name → (N, n) float32 the trained codes themselves (the mixture's anchors);
            None when only the statistics are known.
    """

    mean: dict[str, torch.Tensor]
    std: dict[str, torch.Tensor]
    count: int
    rows: dict[str, torch.Tensor] | None = None

    @classmethod
    def from_model(cls, model: GANHead) -> CodeStatistics:
        """Statistics of ``model``'s three embedding tables (all rows)."""
        mean, std = {}, {}
        for name in TABLES:
            weight = getattr(model, name).weight.detach().to("cpu", torch.float32)
            mean[name] = weight.mean(dim=0)
            std[name] = weight.std(dim=0, correction=0)
        return cls(mean=mean, std=std, count=model.n_codes, rows=_rows(model.state_dict()))

    def with_rows(self, model_state: dict[str, torch.Tensor]) -> CodeStatistics:
        """These statistics with the trained code rows of a model state dict (``z_shape.weight`` …)."""
        return dataclasses.replace(self, rows=_rows(model_state))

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


def _rows(model_state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor] | None:
    try:
        return {name: model_state[f"{name}.weight"].detach().to("cpu", torch.float32) for name in TABLES}
    except KeyError:
        return None


def anchor_order(rows: torch.Tensor, seed: int, salt: int) -> np.ndarray:
    """(N,) int64 row indices in farthest-point order over the whitened ``rows``.

    The first index is drawn from ``default_rng([seed, ANCHOR_STREAM, salt])``; each next one is the
    row farthest (in per-dimension std units) from all rows taken so far, ties to the lower index.
    """
    x = rows.to(torch.float64).numpy()
    x = (x - x.mean(axis=0)) / np.maximum(x.std(axis=0), 1e-8)
    n = len(x)
    first = int(np.random.default_rng([int(seed), ANCHOR_STREAM, int(salt)]).integers(n))
    order = [first]
    dist = ((x - x[first]) ** 2).sum(axis=1)
    for _ in range(n - 1):
        nxt = int(np.argmax(dist))
        order.append(nxt)
        dist = np.minimum(dist, ((x - x[nxt]) ** 2).sum(axis=1))
    return np.asarray(order, dtype=np.int64)


def sample_codes(
    stats: CodeStatistics,
    seed: int,
    count: int,
    truncation: float = 1.0,
    start: int = 0,
    sampler: str = DEFAULT_SAMPLER,
) -> LatentCodes:
    """Draw ``count`` avatars' codes (avatars ``start .. start + count − 1`` of seed ``seed``).

    Args:
        stats: the trained codes' statistics (and rows, for the mixture).
        seed: batch seed (≥ 0).
        count: number of avatars B.
        truncation: diversity factor t ≥ 0 on the noise (0 = the anchors, or the mean for ``gaussian``).
        start: index of the first avatar.
        sampler: one of `SAMPLERS` (see the module docstring).

    Returns:
        `LatentCodes` with (B, n_s), (B, n_d), (B, n_c) float32 CPU tensors.

    Raises:
        UserError: negative truncation, seed or count; an unknown sampler; a mixture without rows.
    """
    if truncation < 0:
        raise UserError(f"--truncation {truncation}: expected ≥ 0")
    if count < 0:
        raise UserError(f"--count {count}: expected ≥ 0")
    if sampler not in SAMPLERS:
        raise UserError(f"sampler {sampler!r}: expected one of {', '.join(SAMPLERS)}")
    if sampler == "mixture" and not stats.rows:
        raise UserError("sampler 'mixture': the checkpoint's code tables are missing (use sampler 'gaussian')")
    anchors: dict[str, np.ndarray] = {}
    if sampler == "mixture" and count:
        shape_order = anchor_order(stats.rows["z_shape"], seed, 0)
        colour_order = anchor_order(stats.rows["z_color"], seed, 1)
        anchors = {"z_shape": shape_order, "z_detail": shape_order, "z_color": colour_order}
    rows: dict[str, list[torch.Tensor]] = {name: [] for name in TABLES}
    for i in range(start, start + count):
        gen = avatar_generator(seed, i)
        for name in TABLES:  # one independent draw per table, in this fixed order
            eps = torch.randn(stats.mean[name].shape[0], generator=gen, dtype=torch.float64).to(torch.float32)
            if anchors:
                table = stats.rows[name]
                centre = table[int(anchors[name][i % len(table)])]
                rows[name].append(centre + truncation * KERNEL_WIDTH * stats.std[name] * eps)
            else:
                rows[name].append(stats.mean[name] + truncation * stats.std[name] * eps)
    dims = stats.dims()
    stacked = [
        torch.stack(rows[name]) if rows[name] else torch.zeros(0, d) for name, d in zip(TABLES, dims, strict=True)
    ]
    return LatentCodes(*stacked)


def sample_betas(seed: int, index: int, truncation: float, betas_std: float = 1.0, n_betas: int = 100) -> np.ndarray:
    """(100,) float64 identity β of avatar ``index`` of seed ``seed``: clipped N(0, (t · betas_std)²), rest 0."""
    rng = np.random.default_rng([int(seed), int(index), BETAS_STREAM])
    eps = np.clip(rng.standard_normal(n_betas), -BETAS_CLIP, BETAS_CLIP)
    return np.pad(truncation * betas_std * eps, (0, 100 - n_betas))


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
