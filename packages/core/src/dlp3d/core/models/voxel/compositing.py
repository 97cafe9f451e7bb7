"""Compositing of placed particles and the background, exactly as in the paper (all sums in fp32).

RGB voxels (3D-DLP-VC), with ᾱ_m = z_t^m · α_m(u):
    w_m = ᾱ_m / (Σ_j ᾱ_j + 1e-9),  c_obj = Σ_m w_m c_m,  m_bg = 1 − min(1, Σ_m ᾱ_m),
    x̂ = m_bg · c_bg + (1 − m_bg) · c_obj.
Occupancy voxels (3D-DLP-V), noisy-OR in log space then union with the background:
    log(1 − π_obj) = Σ_m log1p(−z_t^m π_m),  π_rec = 1 − (1 − π_bg)(1 − π_obj).

The functions take either full per-particle fields (``[B, M, ...]``, used by the tests and for masks) or the
particle sums computed by scattering local windows (:mod:`dlp3d.core.models.voxel.stn`), which is what the
model uses in training.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "COMPOSITE_EPS",
    "composite_rgb_from_sums",
    "composite_rgb",
    "composite_occ_from_logsum",
    "composite_occ",
    "log1m_clamped",
]

COMPOSITE_EPS = 1e-9
_P_MAX = 1.0 - 1e-6


def composite_rgb_from_sums(
    sum_alpha: torch.Tensor,
    sum_alpha_rgb: torch.Tensor,
    bg_rgb: torch.Tensor,
    *,
    scale_objects: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``sum_alpha [B, 1, ...]`` = Σ ᾱ_m, ``sum_alpha_rgb [B, 3, ...]`` = Σ ᾱ_m c_m, ``bg_rgb [B, 3, ...]``.

    ``scale_objects=False`` is the authors' code's form ``x̂ = m_bg c_bg + c_obj`` (no ``(1 − m_bg)``).
    Returns ``(x̂ [B, 3, ...], m_bg [B, 1, ...])``.
    """
    sum_alpha, sum_alpha_rgb, bg_rgb = sum_alpha.float(), sum_alpha_rgb.float(), bg_rgb.float()
    c_obj = sum_alpha_rgb / (sum_alpha + COMPOSITE_EPS)
    m_bg = 1.0 - sum_alpha.clamp(max=1.0)
    if not scale_objects:
        return m_bg * bg_rgb + c_obj, m_bg
    return m_bg * bg_rgb + (1.0 - m_bg) * c_obj, m_bg


def composite_rgb(
    alpha: torch.Tensor, rgb: torch.Tensor, z_t: torch.Tensor, bg_rgb: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Dense form: ``alpha [B, M, 1, ...]``, ``rgb [B, M, 3, ...]`` placed fields, ``z_t [B, M]``.

    Returns ``(x̂ [B, 3, ...], m_bg [B, 1, ...], w [B, M, 1, ...])`` with w the normalised densities.
    """
    shape = (*z_t.shape, *([1] * (alpha.dim() - 2)))
    a_bar = z_t.float().reshape(shape) * alpha.float()
    s = a_bar.sum(1)
    w = a_bar / (s.unsqueeze(1) + COMPOSITE_EPS)
    x_hat, m_bg = composite_rgb_from_sums(s, (a_bar * rgb.float()).sum(1), bg_rgb)
    return x_hat, m_bg, w


def log1m_clamped(p: torch.Tensor) -> torch.Tensor:
    """log(1 − p) for p in [0, 1], with p clamped to ≤ 1 − 1e-6 so it stays finite."""
    return torch.log1p(-p.float().clamp(0.0, _P_MAX))


def composite_occ_from_logsum(
    log1m_obj: torch.Tensor, bg_logit: torch.Tensor, bg_factor: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """``log1m_obj [B, 1, ...]`` = Σ_m log(1 − z_t π_m); ``bg_logit [B, 1, ...]`` background occupancy logits;
    ``bg_factor`` r (a scalar tensor) scales the background's occupancy to r·π_bg (None: r = 1).

    Returns ``(π_rec, log(1 − π_rec))``, the latter computed stably as logsigmoid(−ℓ_bg) + Σ log(1 − z_t π_m).
    """
    if bg_factor is None:
        log_bg = F.logsigmoid(-bg_logit.float())
    else:
        log_bg = log1m_clamped(bg_factor * torch.sigmoid(bg_logit.float()))
    log1m_rec = log_bg + log1m_obj.float()
    return -torch.expm1(log1m_rec), log1m_rec


def composite_occ(prob: torch.Tensor, z_t: torch.Tensor, bg_logit: torch.Tensor) -> torch.Tensor:
    """Dense form: ``prob [B, M, 1, ...]`` placed particle probabilities, ``z_t [B, M]`` → π_rec
    ``[B, 1, ...]``."""
    shape = (*z_t.shape, *([1] * (prob.dim() - 2)))
    logsum = log1m_clamped(z_t.float().reshape(shape) * prob.float()).sum(1)
    return composite_occ_from_logsum(logsum, bg_logit)[0]
