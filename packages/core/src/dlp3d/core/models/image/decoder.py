"""Likelihood (decoder) modules: per-particle glimpse decoder and full-resolution background decoder."""

from __future__ import annotations

from torch import nn

from .nets import UpCNN

__all__ = ["GlimpseDecoder", "BackgroundDecoder"]


class GlimpseDecoder(nn.Module):
    """Particle appearance ``z_f [N, d]`` → patch logits ``[N, c_out, g, g]`` in canonical glimpse
    coordinates.

    ``c_out`` is 4 (α + RGB) for the RGB branch, 1 for the depth branch, 5 (α + RGB + depth) for the unified
    RGB-D latent. The model applies the sigmoids.
    """

    def __init__(self, d: int, glimpse: int, widths: list[int], hidden: int, c_out: int):
        super().__init__()
        self.net = UpCNN(d, list(reversed(widths)), glimpse, c_out, hidden)

    def forward(self, z):
        return self.net(z)


class BackgroundDecoder(nn.Module):
    """Background ``z_bg [B, d]`` → image logits ``[B, c_out, H, W]`` at the full image resolution.

    Starts from a ``H / 2^len(widths)`` map and upsamples ×2 once per width (mirrors the background encoder),
    so the output size is exactly the input's for any supported ``image_size``.
    """

    def __init__(self, d: int, size: int, widths: list[int], hidden: int, c_out: int):
        super().__init__()
        start = size // (2 ** len(widths))
        self.net = UpCNN(d, list(reversed(widths)), size, c_out, hidden, start_size=start)

    def forward(self, z):
        return self.net(z)
