"""2D convolutional building blocks of the image particle models (GroupNorm + GELU conv blocks, as DLP)."""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["conv_block", "DownCNN", "UpCNN", "mlp"]


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(c, 8), c)


def conv_block(c_in: int, c_out: int, stride: int = 1, padding_mode: str = "zeros") -> nn.Sequential:
    """3×3 conv (stride 1 or 2) → GroupNorm → GELU. ``[N, c_in, h, w] -> [N, c_out, h/stride, w/stride]``.

    padding_mode: as ``nn.Conv2d`` ('zeros', 'replicate', ...)."""
    conv = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, padding_mode=padding_mode)
    return nn.Sequential(conv, _gn(c_out), nn.GELU())


def mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    """Two-layer MLP with GELU."""
    return nn.Sequential(nn.Linear(d_in, hidden), nn.GELU(), nn.Linear(hidden, d_out))


class DownCNN(nn.Module):
    """Image → flattened feature map. ``[N, c_in, S, S] -> [N, widths[-1] · (S / 2^n_down)²]``.

    Every stage halves the resolution; with ``first_stride=1`` the first stage keeps it.
    """

    def __init__(self, c_in: int, widths: list[int], size: int, first_stride: int = 2):
        super().__init__()
        layers: list[nn.Module] = []
        c = c_in
        s = size
        for i, w in enumerate(widths):
            stride = first_stride if i == 0 else 2
            layers += [conv_block(c, w, stride), conv_block(w, w)]
            c = w
            s //= stride
        self.net = nn.Sequential(*layers)
        self.out_features = c * s * s

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).flatten(1)


class UpCNN(nn.Module):
    """Latent vector → image. ``[N, d_in] -> [N, c_out, size, size]`` (pre-activation logits).

    An MLP maps the latent to a ``widths[0] × s0 × s0`` map, ``s0 = size / 2^(len(widths) − 1)``
    (``len(widths)`` upsampling stages when ``start_size`` is given instead), followed by nearest ×2
    upsampling + conv blocks and a 1×1 output conv.
    """

    def __init__(
        self, d_in: int, widths: list[int], size: int, c_out: int, hidden: int, start_size: int | None = None
    ):
        super().__init__()
        n_up = len(widths) - 1 if start_size is None else int(round(math.log2(size // start_size)))
        s0 = size // (2**n_up)
        if s0 * 2**n_up != size:
            raise ValueError(f"UpCNN: size {size} is not start size × 2^{n_up}")
        self.s0, self.c0 = s0, widths[0]
        self.fc = nn.Sequential(nn.Linear(d_in, hidden), nn.GELU(), nn.Linear(hidden, widths[0] * s0 * s0))
        layers: list[nn.Module] = [conv_block(widths[0], widths[0])]
        c = widths[0]
        for i in range(n_up):
            w = widths[min(i + 1, len(widths) - 1)]
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), conv_block(c, w)]
            c = w
        layers.append(nn.Conv2d(c, c_out, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.fc(z).view(-1, self.c0, self.s0, self.s0)
        return self.net(h)
