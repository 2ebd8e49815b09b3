"""``sample``: a new avatar's codes and identity β (``source.mode: sample``).

Avatar ``index`` of the batch seed (``batch.seed``) is drawn by `pipeline.model.sampling`
(`sample_codes` with ``source.sampler``, default the mixture over the trained codes, and
`sample_betas`): it depends only on (batch seed, index), the truncation ``t``
(``source.truncation``), the sampler and the checkpoint, and is the same avatar that
``ganhead sample --seed S`` and ``ganhead eval generate`` draw as number ``index``. The checkpoint
holds no statistics of β, so β is drawn from FLAME's shape prior, the distribution the synthetic
training scans use: ``β_k = t · betas_std · clip(ε_k, ±2.5)`` for the first ``n_betas``
coefficients (the rest 0). ``t = 0`` gives the anchors' codes (the mean for ``gaussian``) in
FLAME's mean shape.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from pydantic import Field

from pipeline.model.samplers import DEFAULT_SAMPLER, DEFAULT_TRUNCATION, Sampler
from pipeline.runner.stage import AVATAR, Artifact, Stage, StageContext, StageSettings


class SampleSettings(StageSettings):
    """Settings of `SampleStage`: ``source.truncation``, ``source.sampler`` and ``batch.seed``."""

    truncation: float = Field(
        DEFAULT_TRUNCATION,
        ge=0.0,
        le=2.0,
        description="Diversity factor: scales the latent distribution when sampling (0: the trained codes "
        "themselves, or the mean for gaussian).",
    )
    betas_std: float = Field(1.0, ge=0.0, le=3.0, description="Standard deviation of β before truncation.")
    n_betas: int = Field(100, ge=0, le=100, description="Identity coefficients β drawn; the rest stay 0.")
    sampler: Sampler = Field(
        DEFAULT_SAMPLER,
        description="mixture: noise around the trained codes, a crowd covers them all (every hair family and "
        "skin tone) before one repeats; gaussian: the paper's per-dimension Gaussian over the codes.",
    )
    batch_seed: int = Field(
        description="The batch seed, batch.seed (the runner sets it): avatar i of seed S is the same "
        "avatar in `ganhead run`, `ganhead sample` and `ganhead eval generate`.",
    )


class SampleStage(Stage):
    """Sample an avatar's GANHead codes and identity β from its seed and the checkpoint's code statistics."""

    name = "sample"
    version = 2
    Settings = SampleSettings
    inputs = (AVATAR,)
    outputs = ("codes",)

    @classmethod
    def settings_from_config(cls, config: Any) -> SampleSettings:
        source = config.source
        return SampleSettings(truncation=source.truncation, sampler=source.sampler, batch_seed=config.batch.seed)

    def run(self, inputs: Mapping[str, Artifact], settings: SampleSettings, ctx: StageContext) -> dict[str, dict]:
        from pipeline.build.codes import AvatarCodes, latent_hash
        from pipeline.model.sampling import sample_betas, sample_codes
        from pipeline.stages._artifacts import save_codes

        trained = ctx.resource("ganhead")
        seed, index = settings.batch_seed, ctx.avatar.index
        drawn = sample_codes(trained.code_stats, seed, 1, settings.truncation, start=index, sampler=settings.sampler)
        folder = ctx.output_dir("codes")
        codes = AvatarCodes(
            avatar_id=ctx.avatar.id,
            z_shape=drawn.z_shape[0].numpy().astype(np.float32),
            z_detail=drawn.z_detail[0].numpy().astype(np.float32),
            z_color=drawn.z_color[0].numpy().astype(np.float32),
            betas=sample_betas(seed, index, settings.truncation, settings.betas_std, settings.n_betas),
            path=folder,
        )
        facts = {
            "source": "sample",
            "seed": ctx.avatar.seed,
            "batch_seed": seed,
            "index": index,
            "sampler": settings.sampler,
            "truncation": settings.truncation,
            "latent_hash": latent_hash(codes),
        }
        save_codes(folder, codes, {}, facts)
        return {"codes": facts}
