"""Keypoint-proposal prior: a patch-wise CNN followed by a spatial softmax (SSM) per patch.

The image ``[B, C, H, W]`` is cut into a regular ``P × P`` grid of non-overlapping ``p × p`` patches
(``P = H / p``, ``K = P²`` proposals). One small CNN, shared by all patches and applied to each patch
independently (the patches are folded into the batch axis — no loop), maps a patch to a single-channel
heatmap; the spatial softmax turns the heatmap into a 2D keypoint (its mean) and a per-axis variance, in
patch-local normalised coordinates, which are then mapped to global image coordinates:

    μ_global = c_patch + μ_local / P,     var_global = var_local / P²

where ``c_patch`` is the patch centre (align_corners=False pixel-centre convention, (x, y) order).
Proposals are ordered row-major over patches (patch row i = image y, patch column j = image x).

The CNN pads by replication, so a uniform patch (empty space, a plain table top) gives an exactly flat
heatmap — the largest variance, i.e. the least certain proposal — whatever the weights. With zero padding
the patch border alone makes a peaked heatmap on a uniform patch, and in our cpu-preset run the selection
settled on such empty patches in every scene (docs/EVALUATION.md, 3D-DLP-D).
"""

from __future__ import annotations

import torch
from torch import nn

from .nets import conv_block

__all__ = ["spatial_softmax", "patchify", "patch_centres", "PatchSSMPrior"]


def _pixel_centres(n: int, device, dtype) -> torch.Tensor:
    """Normalised centres (2 i + 1) / n − 1 of n pixels, ``[n]``."""
    return (2.0 * torch.arange(n, device=device, dtype=dtype) + 1.0) / n - 1.0


def spatial_softmax(heat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Spatial softmax of heatmaps.

    heat: ``[N, h, w]`` logits. Returns ``mu [N, 2]`` (x, y) = E_p[u] and ``var [N, 2]`` = E_p[(u − mu)²]
    per axis, with p = softmax over the h·w pixels and u the pixel centres in [-1, 1] (x indexes w).
    """
    if heat.dim() != 3:
        raise ValueError(f"spatial_softmax: heat must be [N, h, w], got shape {tuple(heat.shape)}")
    n, h, w = heat.shape
    p = torch.softmax(heat.float().reshape(n, h * w), dim=-1).reshape(n, h, w)
    xs = _pixel_centres(w, heat.device, p.dtype)
    ys = _pixel_centres(h, heat.device, p.dtype)
    px = p.sum(1)  # [N, w] marginal over rows
    py = p.sum(2)  # [N, h]
    mx = (px * xs).sum(-1)
    my = (py * ys).sum(-1)
    vx = (px * (xs - mx[:, None]) ** 2).sum(-1)
    vy = (py * (ys - my[:, None]) ** 2).sum(-1)
    return torch.stack([mx, my], -1), torch.stack([vx, vy], -1)


def patchify(x: torch.Tensor, p: int) -> torch.Tensor:
    """``[B, C, H, W] -> [B · K, C, p, p]`` non-overlapping patches, row-major (K = (H/p)·(W/p))."""
    b, c, h, w = x.shape
    ph, pw = h // p, w // p
    x = x.reshape(b, c, ph, p, pw, p).permute(0, 2, 4, 1, 3, 5)
    return x.reshape(b * ph * pw, c, p, p)


def patch_centres(n_rows: int, n_cols: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Normalised (x, y) centres of an ``n_rows × n_cols`` patch grid, row-major, ``[n_rows · n_cols, 2]``."""
    ys = _pixel_centres(n_rows, device, dtype)
    xs = _pixel_centres(n_cols, device, dtype)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)


class PatchSSMPrior(nn.Module):
    """``x [B, C, H, W] -> (proposals [B, K, 2], proposal_var [B, K, 2])`` in global normalised
    coordinates."""

    def __init__(self, in_channels: int, patch_size: int, channels: int):
        super().__init__()
        self.patch_size = patch_size
        self.cnn = nn.Sequential(
            conv_block(in_channels, channels, padding_mode="replicate"),
            conv_block(channels, channels, padding_mode="replicate"),
            conv_block(channels, channels, padding_mode="replicate"),
            nn.Conv2d(channels, 1, 1),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, _, h, w = x.shape
        p = self.patch_size
        heat = self.cnn(patchify(x, p))[:, 0]  # [B·K, p, p]
        mu_local, var_local = spatial_softmax(heat)
        n_rows, n_cols = h // p, w // p
        k = n_rows * n_cols
        scale = torch.tensor([1.0 / n_cols, 1.0 / n_rows], device=x.device)
        centres = patch_centres(n_rows, n_cols, x.device)
        mu = centres[None] + mu_local.reshape(b, k, 2) * scale
        var = var_local.reshape(b, k, 2) * scale**2
        return mu, var
