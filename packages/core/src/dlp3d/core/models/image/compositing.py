"""Depth-ordered compositing of placed particle glimpses over the background (DLPv3 stitching).

For every canvas pixel ``u`` and particle ``m`` with placed alpha ``α_m(u)`` ∈ [0, 1], placed colour
``c_m(u)`` (RGB, and the normalised depth for 3D-DLP-D), transparency ``z_t^m`` and composition order
``z_c^m``, the implemented formula is exactly::

    a_m(u)   = z_t^m · α_m(u)                                  particle coverage
    w_m(u)   = a_m(u) · σ(−z_c^m) / (Σ_n a_n(u) · σ(−z_c^n) + ε)  depth-ordered weights (over particles)
    fg_m(u)  = w_m(u) · a_m(u)                                 entity mask of particle m
    α(u)     = Σ_m fg_m(u)                                     effective foreground mask (≤ 1)
    bg_mask  = 1 − α(u)
    x̂(u)     = bg_mask(u) · x_bg(u) + Σ_m fg_m(u) · c_m(u)

i.e. ``x̂ = α ⊙ x̂_fg + (1 − α) ⊙ x̂_bg`` with ``x̂_fg = Σ_m fg_m c_m / α`` (the paper's 3D-DLP-D compositing).
A particle with smaller ``z_c`` gets the larger weight where particles overlap (it is "in front"); a lone
particle with ``α_m = 1, z_t = 1`` fully covers the background; ``{fg_m} ∪ {bg_mask}`` is a partition of
unity, which makes the entity masks directly usable as a soft segmentation.
"""

from __future__ import annotations

import torch

__all__ = ["composite", "EPS"]

EPS = 1e-5


def composite(
    alpha: torch.Tensor,
    colour: torch.Tensor,
    z_t: torch.Tensor,
    z_c: torch.Tensor,
    bg: torch.Tensor,
    eps: float = EPS,
) -> dict[str, torch.Tensor]:
    """Composites particles over the background.

    alpha ``[B, M, 1, H, W]``, colour ``[B, M, C, H, W]``, z_t ``[B, M]``, z_c ``[B, M]``,
    bg ``[B, C, H, W]``.
    Returns ``recon [B, C, H, W]``, ``masks [B, M, H, W]`` (fg_m), ``bg_mask [B, 1, H, W]``,
    ``weights [B, M, H, W]`` (w_m).
    """
    a = z_t[:, :, None, None, None] * alpha  # [B, M, 1, H, W]
    s = a * torch.sigmoid(-z_c)[:, :, None, None, None]
    w = s / (s.sum(1, keepdim=True) + eps)
    fg = w * a  # [B, M, 1, H, W]
    alpha_eff = fg.sum(1)  # [B, 1, H, W]
    bg_mask = 1.0 - alpha_eff
    recon = bg_mask * bg + (fg * colour).sum(1)
    return {"recon": recon, "masks": fg[:, :, 0], "bg_mask": bg_mask, "weights": w[:, :, 0]}
