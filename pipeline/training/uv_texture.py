"""The linear face-texture model of the ``anchored`` preset, fitted in closed form before stage 2.

Every prepared scan carries its colour unwrapped into the head model's face atlas
(``uv_texture`` (R, R, 3) uint8 sRGB and ``uv_valid`` (R, R) bool, see `pipeline.data.prepare`).
The model is a masked PCA over those textures: the per-texel mean over the scans that show the
texel, the scans' textures with the unseen texels filled by that mean, and the K leading
principal components scaled by their standard deviation, so that whitened coefficients
``c ~ N(0, I)`` give ``texture = mean + Σ_k c_k · basis_k``. Each scan's coefficients become the
first K columns of its z_color row (stage 2 refines them with the colour loss); coverage, the
fraction of scans showing a texel, gates where the texture path is trusted.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.errors import UserError
from pipeline.model.ganhead import GANHead
from pipeline.training.dataset import load_prepared

UV_KEYS = ("uv_texture", "uv_valid", "uv_atlas_sha256")


def atlas_digest(model: GANHead) -> str:
    """sha256 of the model's face atlas (as `pipeline.model.template_prior.face_atlas` computes it)."""
    prior = model.template_prior
    assert prior is not None
    return hashlib.sha256(prior.atlas_uvs.numpy().tobytes() + prior.atlas_uv_faces.numpy().tobytes()).hexdigest()


def fit_texture_pca(textures: np.ndarray, valid: np.ndarray, k: int) -> dict[str, np.ndarray]:
    """Masked PCA of (N, R, R, 3) float textures in [0, 1] with (N, R, R) validity.

    Returns:
        ``mean`` (R, R, 3), ``basis`` (k, R, R, 3) (σ-scaled components; zeros beyond rank),
        ``coefficients`` (N, k) whitened, ``coverage`` (R, R) in [0, 1], ``explained`` (k,)
        fraction of the variance per component.
    """
    n = textures.shape[0]
    w = valid[..., None].astype(np.float64)
    count = w.sum(axis=0)
    mean = np.where(count > 0, (textures * w).sum(axis=0) / np.maximum(count, 1.0), 0.5)
    filled = np.where(w > 0, textures, mean[None])
    x = (filled - mean[None]).reshape(n, -1)
    gram = x @ x.T
    eigval, eigvec = np.linalg.eigh(gram)
    order = np.argsort(eigval)[::-1]
    eigval, eigvec = np.maximum(eigval[order], 0.0), eigvec[:, order]
    rank = int(min(k, max(n - 1, 0), int((eigval > 1e-9 * max(float(eigval[0]) if n else 0.0, 1e-30)).sum())))
    basis = np.zeros((k, x.shape[1]))
    coeffs = np.zeros((n, k))
    for i in range(rank):
        singular = np.sqrt(eigval[i])
        direction = x.T @ eigvec[:, i] / singular  # unit principal direction
        std = singular / np.sqrt(n)
        basis[i] = direction * std
        coeffs[:, i] = x @ direction / std
    total = float(eigval.sum()) or 1.0
    explained = np.zeros(k)
    explained[:rank] = eigval[:rank] / total
    r = textures.shape[1]
    return {
        "mean": mean.astype(np.float32),
        "basis": basis.reshape(k, r, r, 3).astype(np.float32),
        "coefficients": coeffs.astype(np.float32),
        "coverage": (count[..., 0] / max(n, 1)).astype(np.float32),
        "explained": explained.astype(np.float32),
    }


@torch.no_grad()
def init_uv_texture_model(model: GANHead, cache: Path, scan_ids: list[str]) -> dict[str, Any]:
    """Fit the texture model to a prepared cache and write it into ``model`` (buffers and z_color[:, :K]).

    Args:
        model: an ``anchored``-style model whose code rows follow ``scan_ids``.
        cache: the prepared cache folder (``<id>.npz`` per scan).
        scan_ids: the code rows' scan ids, in order.

    Returns:
        A summary for the run's provenance (scans, explained variance, mean coverage).

    Raises:
        UserError: a scan lacks the unwrapped texture or was unwrapped into another atlas.
    """
    prior = model.template_prior
    k = model.preset.uv_components
    assert prior is not None and k > 0
    digest = atlas_digest(model)
    textures, valid = [], []
    for scan_id in scan_ids:
        path = cache / f"{scan_id}.npz"
        arrays = load_prepared(path, UV_KEYS)
        if str(arrays["uv_atlas_sha256"]) != digest:
            raise UserError(f"{path}: uv_atlas_sha256: unwrapped into another face atlas; prepare the data again")
        textures.append(arrays["uv_texture"].astype(np.float32) / 255.0)
        valid.append(arrays["uv_valid"].astype(bool))
    fit = fit_texture_pca(np.stack(textures), np.stack(valid), k)
    prior.uv_mean.copy_(torch.from_numpy(np.transpose(fit["mean"], (2, 0, 1)).copy()))
    prior.uv_basis.copy_(torch.from_numpy(np.transpose(fit["basis"], (0, 3, 1, 2)).copy()).to(prior.uv_basis.dtype))
    prior.uv_coverage.copy_(torch.from_numpy(fit["coverage"][None].copy()))
    model.z_color.weight[:, :k] = torch.from_numpy(fit["coefficients"]).to(model.z_color.weight.dtype)
    return {
        "scans": len(scan_ids),
        "components": k,
        "explained": [round(float(e), 4) for e in fit["explained"]],
        "mean_coverage": round(float(fit["coverage"].mean()), 4),
    }
