"""The GANHead model container: G (generator + occupancy MLP), N, T, D, C and the latent codes.

A trainer, sampler or fitter uses named methods, not ``forward``. Frames: every point argument is
in the model frame (`pipeline.model.deformer.ModelFrame`, FLAME ×6); ``x_c`` are canonical-with-β
points, ``x_n`` neutral points (x_c + D(x_c, β)), ``x_d`` deformed points. Per-subject tensors
have a leading batch B; point tensors are (B, N, 3). Codes are auto-decoded: one zero-initialised
embedding row per training scan (docs/model.md §2.8).

The state dict holds only learned weights and codes; FLAME's arrays come from the `HeadModel`
given at construction (its sha256 is `head_model_sha256`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.model.deformer import VAL_PAD, Correspondence, Deformer, ModelFrame, Subject
from pipeline.model.flame import canonical_pose
from pipeline.model.generator import FeatureVolumeGenerator, sample_volume
from pipeline.model.head_model import HeadModel, load_head_model
from pipeline.model.networks import (
    Bases,
    BasesNetwork,
    ColorNetwork,
    DeshapeNetwork,
    NormalNetwork,
    OccupancyNetwork,
)
from pipeline.model.presets import Preset, get_preset
from pipeline.model.template_prior import TemplatePrior, face_atlas, template_surface

UV_PROXIMITY_M = 0.003  # the UV colour path fades out over this distance from the template, metres
EXPRESSION_REACH_MM = (4.0, 6.0)  # the expression gate's falloff outside the template skin, mm
EXPRESSION_ACTIVITY = (0.02, 0.10)  # FLAME's relative expression motion below which E fades out (0 → 1)


@dataclass
class LatentCodes:
    """Latent codes of a batch of avatars.

    Attributes:
        z_shape: (B, n_s) float.
        z_detail: (B, n_d) float.
        z_color: (B, n_c) float.
    """

    z_shape: torch.Tensor
    z_detail: torch.Tensor
    z_color: torch.Tensor


@dataclass
class OccupancyOutput:
    """G's output.

    Attributes:
        logit: (B, N) occupancy logit, positive inside, iso-level 0.
        feature: (B, N, F_s) G's feature f_s (229-d in the paper).
    """

    logit: torch.Tensor
    feature: torch.Tensor


@dataclass
class NormalOutput:
    """N's output.

    Attributes:
        normal: (B, N, 3) unit normal in the neutral canonical space.
        feature: (B, N, F_n) N's feature f_n (256-d in the paper).
    """

    normal: torch.Tensor
    feature: torch.Tensor


@dataclass
class DeformedOccupancy:
    """Occupancy of deformed-space points through their canonical correspondence.

    Attributes:
        logit: (B, N) occupancy logit, `VAL_PAD` where no root converged.
        feature: (B, N, F_s) G's feature, `VAL_PAD` where no root converged.
        x_c: (B, N, 3) canonical-with-β correspondence.
        x_n: (B, N, 3) its neutral point.
        valid: (B, N) bool, a root converged.
        correspondence: the full search result.
    """

    logit: torch.Tensor
    feature: torch.Tensor
    x_c: torch.Tensor
    x_n: torch.Tensor
    valid: torch.Tensor
    correspondence: Correspondence


def _per_subject(code: torch.Tensor) -> torch.Tensor:
    """(B, c) → (B, 1, c), so a code broadcasts over points; (B, N, c) passes through."""
    return code[:, None, :] if code.dim() == 2 else code


class GANHead(nn.Module):
    """GANHead: canonical fields G, N, T, deformation fields D, C, and auto-decoder codes.

    Attributes:
        preset: the sizes.
        generator: z_shape → feature volume (part of G).
        occupancy_net: G's MLP.
        normal_net: N.
        color_net: T.
        deformer: FLAME in the model frame + D (`deshape_net`) + C (`bases_net`).
        z_shape, z_detail, z_color: ``nn.Embedding(n_codes, dim)``, zero-initialised.
        head_model_sha256: the head model the FLAME part was built from.
    """

    def __init__(self, preset: Preset, n_codes: int, head_model: HeadModel, frame: ModelFrame | None = None) -> None:
        super().__init__()
        self.preset = preset
        self.head_model_sha256 = head_model.sha256
        self.generator = FeatureVolumeGenerator(preset.generator, preset.dim_shape)
        self.occupancy_net = OccupancyNetwork(preset.occupancy, preset.generator.out_channels)
        self.normal_net = NormalNetwork(preset.normal, preset.dim_detail, preset.feature_dim)
        self.color_net = ColorNetwork(preset.color, preset.dim_color, preset.feature_dim, preset.normal_feature_dim)
        self.deformer = Deformer(head_model, preset, frame)
        self._activity: tuple[Any, np.ndarray] | None = None  # `_expression_activity`'s tree, built on first use
        self.z_shape = nn.Embedding(n_codes, preset.dim_shape)
        self.z_detail = nn.Embedding(n_codes, preset.dim_detail)
        self.z_color = nn.Embedding(n_codes, preset.dim_color)
        for table in (self.z_shape, self.z_detail, self.z_color):
            nn.init.zeros_(table.weight)
        self.template_prior: TemplatePrior | None = None
        if preset.template_prior or preset.uv_components:
            with torch.no_grad():
                flame = self.deformer.flame
                zeros = torch.zeros(1, flame.n_shape, dtype=flame.v_template.dtype)
                out = flame(zeros, None, canonical_pose(1, zeros.dtype))
            surface = template_surface(head_model, out.vertices[0].numpy(), out.joints[0].numpy())
            atlas = face_atlas(head_model, preset.uv_size) if preset.uv_components else None
            self.template_prior = TemplatePrior(surface, self.frame.scale, atlas, preset.uv_components)
        if preset.template_prior:
            last = self.occupancy_net.mlp.layers[-1]
            with torch.no_grad():  # the residual starts at 0: the model starts as the template
                for name in ("g", "weight", "bias"):
                    if isinstance(getattr(last, name, None), nn.Parameter):
                        getattr(last, name).zero_()
        self.part_net: nn.Module | None = None
        if preset.part_classes:
            width = max(16, self.occupancy_net.feature_dim // 2)
            self.part_net = nn.Sequential(
                nn.Linear(self.occupancy_net.feature_dim, width), nn.ReLU(), nn.Linear(width, preset.part_classes)
            )

    @classmethod
    def from_preset(
        cls,
        name: str,
        n_codes: int,
        head_model: HeadModel | None = None,
        seed: int = 0,
        frame: ModelFrame | None = None,
    ) -> GANHead:
        """Build a freshly initialised model, deterministically for ``seed``.

        Args:
            name: preset name (``paper`` or ``small``).
            n_codes: rows of each code table (training scans).
            head_model: FLAME-layout head model (metres); None loads the default
                (`pipeline.model.head_model.load_head_model`).
            seed: initialisation seed; the global RNG state is left untouched.
            frame: model frame; None centres on the template (`ModelFrame.for_head_model`).

        Raises:
            UserError: unknown preset, or the default head model cannot be loaded.
        """
        preset = get_preset(name)
        model = head_model if head_model is not None else load_head_model()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return cls(preset, n_codes, model, frame)

    # ------------------------------------------------------------------------------ parts
    @property
    def frame(self) -> ModelFrame:
        return self.deformer.frame

    @property
    def deshape_net(self) -> DeshapeNetwork:
        """D."""
        return self.deformer.deshape_net

    @property
    def bases_net(self) -> BasesNetwork:
        """C."""
        return self.deformer.bases_net

    @property
    def n_codes(self) -> int:
        return int(self.z_shape.num_embeddings)

    # ------------------------------------------------------------------------------ codes
    def codes(self, index: torch.Tensor) -> LatentCodes:
        """(B,) int64 scan indices → their auto-decoder codes."""
        return LatentCodes(self.z_shape(index), self.z_detail(index), self.z_color(index))

    @torch.no_grad()
    def sample_codes(self, count: int, generator: torch.Generator, std_scale: float = 1.0) -> LatentCodes:
        """New codes from a per-dimension Gaussian fitted to each trained table (docs/model.md §5.5).

        Each table gets its own standard-normal draw (shape, then detail, then colour, from
        ``generator``): unlike upstream, z_color is independent of z_detail. The std is the
        population std over the table's rows.

        Args:
            count: number of codes B.
            generator: a CPU ``torch.Generator`` (the draw is the same on every device).
            std_scale: diversity / truncation factor on the std.

        Returns:
            `LatentCodes` of batch ``count`` on the model's device.
        """
        out = []
        for table in (self.z_shape, self.z_detail, self.z_color):
            weight = table.weight
            mean, std = weight.mean(dim=0), weight.std(dim=0, correction=0)
            noise = torch.randn(count, weight.shape[1], generator=generator, dtype=torch.float64)
            out.append(mean + std * std_scale * noise.to(device=weight.device, dtype=weight.dtype))
        return LatentCodes(*out)

    # ------------------------------------------------------------------------------ G
    def feature_volume(self, z_shape: torch.Tensor) -> torch.Tensor:
        """(B, n_s) z_shape → (B, C, D, H, W) feature volume over the model frame's [−1, 1]³."""
        return self.generator(z_shape)

    def occupancy(self, x_n: torch.Tensor, volume: torch.Tensor) -> OccupancyOutput:
        """G at neutral canonical points.

        Args:
            x_n: (B, N, 3) neutral points, model frame.
            volume: (B, C, D, H, W) from `feature_volume` (computed once per batch of subjects).
        """
        result = self.occupancy_net(x_n, sample_volume(volume, x_n))
        logit = result.out[..., 0]
        if self.preset.template_prior and self.template_prior is not None:
            logit = logit + self.template_prior.logit(x_n)
        return OccupancyOutput(logit=logit, feature=result.feature)

    def expression_gate(self, x_n: torch.Tensor, volume: torch.Tensor) -> torch.Tensor:
        """(B, N) weight of the expression bases at neutral points: (1 − p(hair) − p(clothing)) × reach.

        Expressions move the face, not what lies on the head: an asset scales E by this gate
        (hair and clothing keep their skinning weights and follow the joints). With the template
        prior, the gate also falls from 1 to 0 between `EXPRESSION_REACH_MM` outside the template's
        skin, so hair the part head takes for skin (bangs over the brows) does not follow the brows.
        1 without a part head.
        """
        if self.part_net is None:
            return torch.ones(x_n.shape[:-1], dtype=x_n.dtype, device=x_n.device)
        probs = torch.softmax(self.part_logits(self.occupancy(x_n, volume).feature), dim=-1)
        return (1.0 - probs[..., 3] - probs[..., 4]).clamp(0.0, 1.0) * self.expression_reach(x_n)

    def expression_reach(self, x_n: torch.Tensor) -> torch.Tensor:
        """(...) where expressions may act at neutral (..., 3) points: 1 without the template prior.

        Falls from 1 to 0 between `EXPRESSION_REACH_MM` outside the template's skin (hair the part
        head takes for skin, such as bangs over the brows, stays put), times `_expression_activity`.
        """
        if self.template_prior is None:
            return torch.ones(x_n.shape[:-1], dtype=x_n.dtype, device=x_n.device)
        outside = -self.template_prior.logit(x_n)  # ≈ millimetres outside the template skin, saturating at 6
        reach = (EXPRESSION_REACH_MM[1] - outside) / (EXPRESSION_REACH_MM[1] - EXPRESSION_REACH_MM[0])
        return reach.clamp(0.0, 1.0) * self._expression_activity(x_n)

    def _expression_activity(self, x_n: torch.Tensor) -> torch.Tensor:
        """(B, N) in [0, 1]: how much FLAME's own expressions move the template near each neutral point.

        The mean over the 4 nearest template vertices of ‖∂v/∂ψ‖ (Frobenius over the 50 ψ), relative to
        the template's 99th percentile, mapped from `EXPRESSION_ACTIVITY` (0 → 1): the scalp, the back of
        the head and the shoulders, which FLAME's expressions leave still, stay still here too.
        """
        if self._activity is None:
            from scipy.spatial import cKDTree

            flame = self.deformer.flame
            dirs = flame.shapedirs[:, :, flame.n_shape :].detach().cpu().double().numpy()
            norm = np.sqrt((dirs**2).sum(axis=(1, 2)))
            norm = norm / max(float(np.percentile(norm, 99)), 1e-12)
            self._activity = (cKDTree(flame.v_template.detach().cpu().double().numpy()), norm)
        tree, norm = self._activity
        points = x_n.detach().reshape(-1, 3).cpu().double().numpy()
        _, nearest = tree.query(points, k=4)
        lo, hi = EXPRESSION_ACTIVITY
        active = np.clip((norm[nearest].mean(axis=1) - lo) / (hi - lo), 0.0, 1.0)
        return torch.from_numpy(active).to(dtype=x_n.dtype, device=x_n.device).reshape(x_n.shape[:-1])

    def part_logits(self, shape_feature: torch.Tensor) -> torch.Tensor:
        """(B, N, F_s) G feature → (B, N, part_classes) part logits (`pipeline.asset.AVATAR_PARTS`).

        Raises:
            ValueError: the preset has no part head.
        """
        if self.part_net is None:
            raise ValueError(f"preset {self.preset.name!r} has no part head")
        return self.part_net(shape_feature)

    def canonical_occupancy(self, x_c: torch.Tensor, betas: torch.Tensor, volume: torch.Tensor) -> OccupancyOutput:
        """G at canonical-with-β points (through D), e.g. for mesh extraction.

        Args:
            x_c: (B, N, 3) canonical-with-β points, model frame.
            betas: (B, 100) identity β.
            volume: (B, C, D, H, W) feature volume.
        """
        return self.occupancy(self.neutral(x_c, betas), volume)

    # ------------------------------------------------------------------------------ D, C
    def neutral(self, x_c: torch.Tensor, betas: torch.Tensor) -> torch.Tensor:
        """D: (B, N, 3) canonical-with-β points, (B, 100) β → (B, N, 3) neutral points."""
        return self.deformer.neutral(x_c, betas)

    def bases(self, x_c: torch.Tensor, betas: torch.Tensor) -> Bases:
        """C at D(x_c, β): W (B, N, 5), P (B, N, 36, 3), E (B, N, 3, 50), model-frame units."""
        return self.deformer.bases(self.neutral(x_c, betas))

    def subject(
        self, betas: torch.Tensor, expression: torch.Tensor | None = None, pose: torch.Tensor | None = None
    ) -> Subject:
        """FLAME bone transforms for (B, 100) β, (B, 50) ψ (None = 0), (B, 15) θ (None = canonical)."""
        return self.deformer.subject(betas, expression, pose)

    # ------------------------------------------------------------------------------ N, T
    def normal(self, x_n: torch.Tensor, z_detail: torch.Tensor, shape_feature: torch.Tensor) -> NormalOutput:
        """N at neutral points.

        Args:
            x_n: (B, N, 3) neutral points, model frame.
            z_detail: (B, n_d) (or (B, N, n_d)) detail code.
            shape_feature: (B, N, F_s) G's feature at the points.

        Returns:
            `NormalOutput` (unit normals, canonical space).
        """
        result = self.normal_net(x_n, _per_subject(z_detail), shape_feature)
        return NormalOutput(normal=F.normalize(result.out, dim=-1), feature=result.feature)

    def color(
        self,
        x_n: torch.Tensor,
        z_color: torch.Tensor,
        thetas: torch.Tensor,
        shape_feature: torch.Tensor,
        normal_feature: torch.Tensor,
    ) -> torch.Tensor:
        """T at neutral points: (B, N, 3) raw RGB, nominally in [−1, 1].

        Args:
            x_n: (B, N, 3) neutral points, model frame.
            z_color: (B, n_c) colour code.
            thetas: (B, 65) θ ⊕ ψ (`Subject.thetas`).
            shape_feature: (B, N, F_s) G's feature.
            normal_feature: (B, N, F_n) N's feature.
        """
        rgb = self.color_net(x_n, _per_subject(z_color), _per_subject(thetas), shape_feature, normal_feature)
        if not self.preset.uv_components or self.template_prior is None:
            return rgb
        return self._blend_uv_colour(rgb, x_n, z_color, shape_feature)

    def _blend_uv_colour(
        self, rgb: torch.Tensor, x_n: torch.Tensor, z_color: torch.Tensor, shape_feature: torch.Tensor
    ) -> torch.Tensor:
        """T's colour blended with the UV texture model near the template's skin and eyes ([−1, 1] RGB)."""
        prior = self.template_prior
        assert prior is not None
        k = self.preset.uv_components
        coeffs = z_color[:, 0, :k] if z_color.dim() == 3 else z_color[:, :k]
        uv, dist = prior.uv_lookup(x_n)
        texture = prior.texture(coeffs)
        uv_rgb = prior.sample_texture(texture, uv) * 2.0 - 1.0
        coverage = prior.sample_texture(prior.uv_coverage[None].expand(x_n.shape[0], -1, -1, -1), uv)[..., 0]
        alpha = torch.clamp((coverage - 0.2) / 0.3, 0.0, 1.0)
        alpha = alpha * torch.exp(-((dist / (UV_PROXIMITY_M * self.frame.scale)) ** 2))
        if self.part_net is not None:
            alpha = alpha * torch.softmax(self.part_logits(shape_feature.detach()), dim=-1)[..., :3].sum(dim=-1)
        return alpha[..., None] * uv_rgb + (1.0 - alpha[..., None]) * rgb

    # ------------------------------------------------------------------------------ queries
    def deformed_occupancy(
        self,
        x_d: torch.Tensor,
        subject: Subject,
        volume: torch.Tensor,
        max_steps: int | None = None,
        exact_init_jacobian: bool = False,
        implicit_grad: bool = False,
    ) -> DeformedOccupancy:
        """G at deformed points: root finding, max-occupancy choice, then G with gradients.

        Args:
            x_d: (B, N, 3) deformed points, model frame.
            subject: target pose and shape.
            volume: (B, C, D, H, W) feature volume of the subjects' z_shape.
            max_steps: Broyden steps (None = preset's stage-1 value).
            exact_init_jacobian: exact initial J⁻¹ (reference training mode).
            implicit_grad: gradients through the root (training / fitting).
        """

        def logits(x_n: torch.Tensor) -> torch.Tensor:
            return self.occupancy(x_n, volume.detach()).logit

        corr = self.deformer.correspondences(
            x_d,
            subject,
            logits,
            max_steps=max_steps,
            exact_init_jacobian=exact_init_jacobian,
            implicit_grad=implicit_grad,
        )
        x_n = self.neutral(corr.x_c, subject.betas)
        out = self.occupancy(x_n, volume)
        pad = torch.tensor(VAL_PAD, dtype=out.logit.dtype, device=out.logit.device)
        return DeformedOccupancy(
            logit=torch.where(corr.valid, out.logit, pad),
            feature=torch.where(corr.valid[..., None], out.feature, pad),
            x_c=corr.x_c,
            x_n=x_n,
            valid=corr.valid,
            correspondence=corr,
        )
