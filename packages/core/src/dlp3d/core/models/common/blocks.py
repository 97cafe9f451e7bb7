"""Shared neural building blocks: GroupNorm + GELU conv blocks (2D and 3D), MLPs, reparameterisation.

Used by the voxel models (3D-DLP-V/-VC) and the image models (2D-DLP/3D-DLP-D).
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = [
    "num_groups",
    "ConvBlock",
    "conv_forward",
    "MLP",
    "reparameterize",
    "beta_from_logit",
    "sample_beta",
    "logit",
]


def logit(p: float) -> float:
    """log(p / (1 − p)) of a probability in (0, 1) (a Python float, for initialisations and priors)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"logit: probability must be in (0, 1), got {p}")
    return math.log(p / (1.0 - p))


def num_groups(channels: int, max_groups: int = 8) -> int:
    """The largest divisor of ``channels`` that is ≤ ``max_groups`` (GroupNorm groups)."""
    for g in range(min(max_groups, channels), 0, -1):
        if channels % g == 0:
            return g
    return 1


class ConvBlock(nn.Module):
    """Conv (3×3[×3]) → GroupNorm → GELU, for ``dims`` = 2 (images) or 3 (voxels).

    ``stride`` 2 halves each spatial size (padding 1, so ``ceil(n / 2)``).
    Input ``[N, in_ch, *spatial]`` → output ``[N, out_ch, *spatial / stride]``.
    """

    def __init__(self, in_ch: int, out_ch: int, *, stride: int = 1, dims: int = 3, kernel: int = 3):
        super().__init__()
        conv = nn.Conv3d if dims == 3 else nn.Conv2d
        self.conv = conv(in_ch, out_ch, kernel, stride=stride, padding=kernel // 2, bias=False)
        self.norm = nn.GroupNorm(num_groups(out_ch), out_ch)
        self.act = nn.GELU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.norm(conv_forward(self.conv, x)))


def conv_forward(conv: nn.Conv2d | nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
    """``conv(x)``; a batch-1 fp32 CPU input goes straight to oneDNN (the same convolution, with autograd).

    ATen's CPU heuristic sends small batch-1 inputs (N·C·D·H ≤ 20480, e.g. a 3-channel 64³ volume — what
    every rollout step encodes) to its reference implementation, 4-5× slower than oneDNN's kernel here.
    """
    if (
        x.shape[0] == 1
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and conv.weight.dtype == torch.float32
        and isinstance(conv.padding, tuple)
        and conv.padding_mode == "zeros"
        and torch.backends.mkldnn.is_available()
        and not torch.is_autocast_enabled("cpu")
    ):
        return torch.ops.aten.mkldnn_convolution(
            x.contiguous(), conv.weight, conv.bias, conv.padding, conv.stride, conv.dilation, conv.groups
        )
    return conv(x)


class MLP(nn.Sequential):
    """Linear → GELU → … → Linear with ``layers`` linear layers (``layers ≥ 1``)."""

    def __init__(self, in_dim: int, hidden: int, out_dim: int, layers: int = 2):
        if layers < 1:
            raise ValueError(f"MLP: layers must be >= 1, got {layers}")
        mods: list[nn.Module] = []
        d = in_dim
        for _ in range(layers - 1):
            mods += [nn.Linear(d, hidden), nn.GELU()]
            d = hidden
        mods.append(nn.Linear(d, out_dim))
        super().__init__(*mods)


def reparameterize(mu: torch.Tensor, logvar: torch.Tensor, sample: bool) -> torch.Tensor:
    """Gaussian reparameterisation: ``mu + exp(logvar / 2) · ε`` (ε from the global RNG), or ``mu``."""
    if not sample:
        return mu
    std = torch.exp(0.5 * logvar.clamp(-20.0, 10.0))
    return mu + std * torch.randn_like(std)


def beta_from_logit(t_logit: torch.Tensor, max_log_conc: float = 9.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Tied Beta concentrations from one logit ℓ: ``a = exp(ℓ)``, ``b = exp(−ℓ)``.

    The mean is ``a / (a + b) = sigmoid(2ℓ)``; ℓ = 0 is the uniform Beta(1, 1); large |ℓ| is a near-certain
    on/off. ℓ is clamped to ±``max_log_conc`` so the concentrations stay finite (fp32 and bf16).
    """
    t_logit = t_logit.float().clamp(-max_log_conc, max_log_conc)
    return torch.exp(t_logit), torch.exp(-t_logit)


def sample_beta(a: torch.Tensor, b: torch.Tensor, sample: bool) -> torch.Tensor:
    """A reparameterised Beta(a, b) sample (training) or its mean (``sample=False``), clamped to [1e-6, 1
    − 1e-6]."""
    if sample:
        z = torch.distributions.Beta(a, b).rsample()
    else:
        z = a / (a + b)
    return z.clamp(1e-6, 1.0 - 1e-6)
