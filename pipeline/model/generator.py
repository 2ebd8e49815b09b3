"""The 3D style-based feature-volume generator of G (docs/model.md §2.2).

z_shape modulates a learned constant volume only through AdaIN styles: a constant
(1, C0, D0, H0, W0) → AdaIN(style of z) → leaky ReLU → ``n_blocks`` × [trilinear upsample ×2,
Conv3d 3×3×3, AdaIN (all but the last block), leaky ReLU]. The volume spans the model frame's
[−1, 1]³: point (x, y, z) maps to volume axes (W, H, D), as `F.grid_sample` reads them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from pipeline.model.presets import GeneratorSpec

ADAIN_EPS = 1e-5


def adain(x: torch.Tensor, style: torch.Tensor, eps: float = ADAIN_EPS) -> torch.Tensor:
    """Adaptive instance normalisation: ``(x − μ) / sqrt(σ² + eps) · s_std + s_mean``.

    Statistics are per sample and channel over the spatial positions, variance unbiased; the
    style's std is used directly (not 1 + std).

    Args:
        x: (B, C, D, H, W) volume.
        style: (B, 2C) float: the first C entries are the means, the last C the stds.

    Returns:
        (B, C, D, H, W) tensor.
    """
    channels = x.shape[1]
    mean = x.mean(dim=(2, 3, 4), keepdim=True)
    var = x.var(dim=(2, 3, 4), keepdim=True, unbiased=True)
    normalized = (x - mean) / torch.sqrt(var + eps)
    style_mean = style[:, :channels, None, None, None]
    style_std = style[:, channels:, None, None, None]
    return normalized * style_std + style_mean


class FeatureVolumeGenerator(nn.Module):
    """z_shape (B, n_s) → feature volume (B, C, D, H, W); (B, 64, 16, 64, 64) in the paper."""

    def __init__(self, spec: GeneratorSpec, dim_shape: int) -> None:
        super().__init__()
        self.spec = spec
        self.const = nn.Parameter(spec.const_init_std * torch.randn(1, spec.base_channels, *spec.base_size))
        self.const_style = nn.Linear(dim_shape, 2 * spec.base_channels)
        convs, styles = [], []
        c_in = spec.base_channels
        for index, c_out in enumerate(spec.block_channels):
            convs.append(nn.Conv3d(c_in, c_out, kernel_size=3, stride=1, padding=1))
            if index < spec.n_blocks - 1:
                styles.append(nn.Linear(dim_shape, 2 * c_out))
            c_in = c_out
        self.convs = nn.ModuleList(convs)
        self.styles = nn.ModuleList(styles)

    @property
    def out_channels(self) -> int:
        return self.spec.out_channels

    def forward(self, z_shape: torch.Tensor) -> torch.Tensor:
        """Generate the feature volume.

        Args:
            z_shape: (B, n_s) float shape codes.

        Returns:
            (B, C, D, H, W) float feature volume over the model frame's [−1, 1]³.
        """
        slope = self.spec.leaky_slope
        batch = z_shape.shape[0]
        h = self.const.expand(batch, *self.const.shape[1:])
        h = F.leaky_relu(adain(h, self.const_style(z_shape)), slope)
        for index, conv in enumerate(self.convs):
            h = F.interpolate(h, scale_factor=2.0, mode="trilinear", align_corners=True)
            h = _conv3d(conv, h)
            if index < len(self.styles):
                h = adain(h, self.styles[index](z_shape))
            h = F.leaky_relu(h, slope)
        return h


ONEDNN_MIN_ROWS = 20480  # torch's CPU conv3d takes oneDNN only when N·C·D·H exceeds this


def _conv3d(conv: nn.Conv3d, h: torch.Tensor) -> torch.Tensor:
    """``conv(h)``; with gradients on, on CPU, as the same convolution with D and W swapped where
    that lets PyTorch pick its oneDNN kernel (it picks a reference kernel, about 10× slower forward
    and backward, when N·C·D·H ≤ `ONEDNN_MIN_ROWS`: a (1, 32, 16, 32, 32) volume, say).

    The swap changes only the order of the sums (float rounding), so inference (no gradients:
    extraction, sampling) keeps the plain call and its bytes; fitting and training take the fast one.
    """
    n, c, d, height, w = h.shape
    if (
        not torch.is_grad_enabled()
        or h.device.type != "cpu"
        or n * c * d * height > ONEDNN_MIN_ROWS
        or n * c * w * height <= ONEDNN_MIN_ROWS
    ):
        return conv(h)
    weight = conv.weight.transpose(2, 4)
    out = F.conv3d(h.transpose(2, 4), weight, conv.bias, conv.stride[::-1], conv.padding[::-1], conv.dilation[::-1])
    return out.transpose(2, 4)


def sample_volume(volume: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Trilinear lookup of a feature volume at points (align_corners=True, zeros outside).

    Args:
        volume: (B, C, D, H, W) feature volume over the model frame's [−1, 1]³.
        points: (B, N, 3) points, model frame; x indexes W, y indexes H, z indexes D.

    Returns:
        (B, N, C) features.
    """
    grid = points[:, :, None, None, :].to(volume.dtype)  # (B, N, 1, 1, 3)
    sampled = F.grid_sample(volume, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return sampled[:, :, :, 0, 0].transpose(1, 2)
