"""Decoder networks: per-particle canonical patches and the full-resolution background.

* :class:`ParticleDecoder` — z_f ``[N, d_obj]`` → MLP → ``base·mults[-1]`` channels on a ``(P / 2^L)³`` seed →
  L upsampling stages (channels ``base·mults`` from coarse to fine) → a ``P³`` patch of logits.
  RGB: 4 channels (α, R, G, B); occupancy: 1 channel whose bias starts at logit(p0) (p0 = 0.05).
* :class:`BackgroundDecoder` — z_bg ``[B, d_bg]`` → seed of ``ceil(n / 2^L)`` per axis → L upsampling stages →
  3³ conv → cropped to exactly the grid ``(D, H, W)`` (any size, cubic or not; no resampling).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dlp3d.core.models.common.blocks import MLP, ConvBlock, logit

__all__ = ["ParticleDecoder", "BackgroundDecoder", "pixel_shuffle_3d"]


def pixel_shuffle_3d(h: torch.Tensor, r: int = 2) -> torch.Tensor:
    """``[N, C·r³, D, H, W]`` → ``[N, C, r·D, r·H, r·W]`` (sub-voxel convolution's rearrangement)."""
    N, Cr, D, H, W = h.shape
    C = Cr // r**3
    h = h.reshape(N, C, r, r, r, D, H, W).permute(0, 1, 5, 2, 6, 3, 7, 4)
    return h.reshape(N, C, D * r, H * r, W * r)


class _UpStack(nn.Module):
    """Seed ``[N, chans[0], *seed]`` → L upsampling stages → ``out_ch`` logits at ``seed · 2^L``.

    Stages 1 … L−1: nearest ×2 upsample + ConvBlock (chans[i] → chans[i+1]); the last stage is a sub-voxel
    convolution: a 3³ conv to ``out_ch · 8`` channels at half resolution, rearranged to full resolution
    (no full-resolution conv: the finest level is where convs cost the most).
    """

    def __init__(self, chans: list[int], out_ch: int):
        super().__init__()
        self.blocks = nn.ModuleList([ConvBlock(chans[i], chans[i + 1]) for i in range(len(chans) - 1)])
        self.out = nn.Conv3d(chans[-1], out_ch * 8, 3, padding=1)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        for blk in self.blocks:
            h = blk(F.interpolate(h, scale_factor=2, mode="nearest"))
        return pixel_shuffle_3d(self.out(h))


class ParticleDecoder(nn.Module):
    """``z_f [N, d_obj]`` → patch logits ``[N, out_ch, P, P, P]``."""

    def __init__(
        self,
        d_obj: int,
        out_ch: int,
        patch_size: int,
        base: int,
        mults: tuple[int, ...],
        hidden: int,
        occ_bias_init: float | None = None,
        alpha_bias_init: float | None = None,
    ):
        super().__init__()
        L = len(mults)
        self.seed = patch_size // 2**L
        if self.seed * 2**L != patch_size or self.seed < 1:
            raise ValueError(f"ParticleDecoder: patch_size {patch_size} must be a multiple of 2^{L}")
        chans = [base * m for m in reversed(mults)]  # coarse → fine
        self.top = chans[0]
        self.fc = MLP(d_obj, hidden, self.top * self.seed**3, layers=2)
        self.up = _UpStack(chans, out_ch)
        if occ_bias_init is not None:
            nn.init.constant_(self.up.out.bias, logit(occ_bias_init))
        if alpha_bias_init is not None:  # channel 0 (alpha) = the first 8 sub-voxel channels of the out conv
            with torch.no_grad():
                self.up.out.bias[:8] = logit(alpha_bias_init)

    @property
    def out_conv(self) -> nn.Conv3d:
        """The final conv (occupancy: every bias starts at logit(p0); RGB: the alpha biases at logit(α0)).

        It is a sub-voxel conv: output channel ``c·8 + i`` becomes sub-voxel ``i`` of patch channel ``c``."""
        return self.up.out

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z).reshape(-1, self.top, self.seed, self.seed, self.seed)
        return self.up(h)


class BackgroundDecoder(nn.Module):
    """``z_bg [B, d_bg]`` → ``[B, out_ch, D, H, W]`` logits at the true grid resolution."""

    def __init__(
        self,
        d_bg: int,
        out_ch: int,
        spatial_shape: tuple[int, int, int],
        base: int,
        mults: tuple[int, ...],
        hidden: int,
        occ_bias_init: float | None = None,
    ):
        super().__init__()
        L = len(mults)
        self.spatial_shape = tuple(int(s) for s in spatial_shape)
        self.seed = tuple(max(1, math.ceil(s / 2**L)) for s in self.spatial_shape)
        chans = [base * m for m in reversed(mults)]
        self.top = chans[0]
        self.fc = MLP(d_bg, hidden, self.top * math.prod(self.seed), layers=2)
        self.up = _UpStack(chans, out_ch)
        if occ_bias_init is not None:
            nn.init.constant_(self.up.out.bias, logit(occ_bias_init))

    @property
    def out_conv(self) -> nn.Conv3d:
        return self.up.out

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z).reshape(-1, self.top, *self.seed)
        y = self.up(h)
        D, H, W = self.spatial_shape
        return y[:, :, :D, :H, :W]
