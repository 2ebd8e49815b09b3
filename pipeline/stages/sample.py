"""``sample``: a new avatar's codes and identity β from its seed (``source.mode: sample``).

The codes are drawn from the checkpoint's per-dimension code statistics
(`pipeline.model.sampling.sample_codes`: ``z = mean + t · std · ε``, one draw per table) as
avatar 0 of the avatar's own seed, so an avatar depends only on its seed (itself derived from
the batch seed and its index), the truncation ``t`` (``source.truncation``) and the checkpoint.
The checkpoint holds no statistics of β, so β is drawn from FLAME's shape prior, the
distribution the synthetic training scans use: ``β_k = t · betas_std · clip(ε_k, ±2.5)`` for the
first ``n_betas`` coefficients (the rest 0), from its own generator, ``numpy`` seeded by
``(seed, 2)``. ``t = 0`` gives the mean codes in FLAME's mean shape.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field

from pipeline.runner.stage import AVATAR, Artifact, Stage, StageContext, StageSettings

if TYPE_CHECKING:
    from pipeline.config import Config

BETAS_CLIP = 2.5  # |ε| bound of the β draw (as `pipeline.data.synth.params`)
BETAS_STREAM = 2  # the β generator is numpy's default_rng([seed, BETAS_STREAM])


class SampleSettings(StageSettings):
    """Settings of `SampleStage`."""

    truncation: float = Field(
        0.7, ge=0.0, le=2.0, description="Diversity factor t on the codes' and β's spread (source.truncation)."
    )
    betas_std: float = Field(1.0, ge=0.0, le=3.0, description="Standard deviation of β before truncation.")
    n_betas: int = Field(100, ge=0, le=100, description="Identity coefficients β drawn; the rest stay 0.")


def sample_betas(seed: int, truncation: float, betas_std: float = 1.0, n_betas: int = 100) -> np.ndarray:
    """(100,) float64 identity β of the avatar with this seed (see the module docstring)."""
    rng = np.random.default_rng([int(seed), BETAS_STREAM])
    eps = np.clip(rng.standard_normal(n_betas), -BETAS_CLIP, BETAS_CLIP)
    return np.pad(truncation * betas_std * eps, (0, 100 - n_betas))


class SampleStage(Stage):
    """Sample an avatar's GANHead codes and identity β from its seed and the checkpoint's code statistics."""

    name = "sample"
    version = 1
    Settings = SampleSettings
    inputs = (AVATAR,)
    outputs = ("codes",)

    @classmethod
    def settings_from_config(cls, config: Config) -> SampleSettings:
        return SampleSettings(truncation=config.source.truncation)

    def run(self, inputs: Mapping[str, Artifact], settings: SampleSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.build.avatar import latent_hash
        from pipeline.build.codes import AvatarCodes
        from pipeline.model.sampling import sample_codes
        from pipeline.stages._artifacts import save_codes

        trained = ctx.resource("ganhead")
        seed = ctx.avatar.seed
        drawn = sample_codes(trained.code_stats, seed, 1, settings.truncation)
        folder = ctx.output_dir("codes")
        codes = AvatarCodes(
            avatar_id=ctx.avatar.id,
            z_shape=drawn.z_shape[0].numpy().astype(np.float32),
            z_detail=drawn.z_detail[0].numpy().astype(np.float32),
            z_color=drawn.z_color[0].numpy().astype(np.float32),
            betas=sample_betas(seed, settings.truncation, settings.betas_std, settings.n_betas),
            path=folder,
        )
        facts = {"source": "sample", "seed": seed, "truncation": settings.truncation, "latent_hash": latent_hash(codes)}
        save_codes(folder, codes, {}, facts)
        return {"codes": facts}
