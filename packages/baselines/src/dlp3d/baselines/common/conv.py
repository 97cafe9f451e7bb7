"""Plain convolutional encoder/decoder stacks for 2D images and 3D voxel grids (AE/VAE backbones).

The encoder halves the resolution once per entry of ``ch_mult`` (stride-2 convolution), the decoder mirrors
it with nearest-neighbour upsampling + convolution (no checkerboard artefacts). Every stage has
``blocks`` residual blocks (GroupNorm → SiLU → conv, twice). Channel widths are ``base_channels × mult``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["conv_nd", "ResBlock", "ConvEncoder", "ConvDecoder", "group_norm"]


def conv_nd(dims: int, *args, **kwargs) -> nn.Module:
    if dims == 2:
        return nn.Conv2d(*args, **kwargs)
    if dims == 3:
        return nn.Conv3d(*args, **kwargs)
    raise ValueError(f"dims must be 2 or 3, got {dims}")


def group_norm(channels: int, max_groups: int = 8) -> nn.GroupNorm:
    """GroupNorm with the largest group count ≤ ``max_groups`` that divides ``channels``."""
    return nn.GroupNorm(math.gcd(channels, max_groups), channels)


class ResBlock(nn.Module):
    """x + conv(SiLU(GN(conv(SiLU(GN(x)))))) with a 1×1 projection when the width changes."""

    def __init__(self, dims: int, c_in: int, c_out: int):
        super().__init__()
        self.body = nn.Sequential(
            group_norm(c_in),
            nn.SiLU(),
            conv_nd(dims, c_in, c_out, 3, padding=1),
            group_norm(c_out),
            nn.SiLU(),
            conv_nd(dims, c_out, c_out, 3, padding=1),
        )
        self.skip = nn.Identity() if c_in == c_out else conv_nd(dims, c_in, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.skip(x) + self.body(x)


class ConvEncoder(nn.Module):
    """``[B, c_in, *S] -> [B, c_out, *S / 2**len(ch_mult)]``."""

    def __init__(
        self, dims: int, c_in: int, c_out: int, base_channels: int, ch_mult: tuple[int, ...], blocks: int
    ):
        super().__init__()
        widths = [base_channels * m for m in ch_mult]
        layers: list[nn.Module] = [conv_nd(dims, c_in, base_channels, 3, padding=1)]
        c = base_channels
        for w in widths:
            layers.append(conv_nd(dims, c, w, 4, stride=2, padding=1))  # halve the resolution
            layers.extend(ResBlock(dims, w, w) for _ in range(blocks))
            c = w
        layers += [group_norm(c), nn.SiLU(), conv_nd(dims, c, c_out, 1)]
        self.net = nn.Sequential(*layers)
        self.downsampling = 2 ** len(ch_mult)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ConvDecoder(nn.Module):
    """``[B, c_in, *s] -> [B, c_out, *s * 2**len(ch_mult)]`` (mirror of :class:`ConvEncoder`)."""

    def __init__(
        self, dims: int, c_in: int, c_out: int, base_channels: int, ch_mult: tuple[int, ...], blocks: int
    ):
        super().__init__()
        widths = [base_channels * m for m in reversed(ch_mult)]
        layers: list[nn.Module] = [conv_nd(dims, c_in, widths[0], 3, padding=1)]
        c = widths[0]
        for w in widths:
            for _ in range(blocks):
                layers.append(ResBlock(dims, c, w))
                c = w
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), conv_nd(dims, c, w, 3, padding=1)]
            c = w
        layers += [group_norm(c), nn.SiLU(), conv_nd(dims, c, c_out, 3, padding=1)]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)
