"""Encoder networks of the voxel particle models (the posterior q(z | x)).

* :class:`GlimpseCNN` — 3D CNN on ``g³`` glimpses → a feature vector (flattened, so it keeps where inside the
  glimpse things are, which the position offset needs).
* :class:`AttributeHead` — per-proposal attributes: offset mean μ = tanh(·) (±1, normalised units) and
  log-variance; scale mean in logit space around logit(glimpse_ratio) and log-variance; one transparency
  logit ℓ giving the tied Beta(exp ℓ, exp −ℓ).
* :class:`VolumeCNN` — strided full-volume 3D CNN → vector (the masked background encoder).
* :class:`InteractionEncoder` — a small pre-norm transformer (RMSNorm) over the M particle tokens and one
  background token; outputs residual (μ, log σ²) for z_f and z_bg. Voxels have no composition-order latent.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from dlp3d.core.models.common.blocks import MLP, ConvBlock, logit

__all__ = ["GlimpseCNN", "AttributeHead", "VolumeCNN", "InteractionEncoder", "conv_out_size"]


def conv_out_size(n: int, levels: int) -> int:
    """Spatial size after ``levels`` stride-2, padding-1, kernel-3 convolutions: ceil(n / 2) each time."""
    for _ in range(levels):
        n = (n - 1) // 2 + 1
    return n


class GlimpseCNN(nn.Module):
    """``[N, C, g, g, g]`` → ``[N, out_dim]``. Level i has ``base·mults[i]`` channels; level 0 uses stride
    ``stem_stride`` (1 keeps g; 2 halves it: a 3-input-channel conv at full glimpse resolution is the least
    efficient convolution on CPUs), every further level halves the size; the final map is flattened into a
    linear layer + GELU."""

    def __init__(
        self, in_ch: int, g: int, base: int, mults: tuple[int, ...], out_dim: int, stem_stride: int = 1
    ):
        super().__init__()
        chans = [base * m for m in mults]
        layers: list[nn.Module] = [ConvBlock(in_ch, chans[0], stride=stem_stride)]
        for i in range(1, len(chans)):
            layers.append(ConvBlock(chans[i - 1], chans[i], stride=2))
        self.conv = nn.Sequential(*layers)
        s = conv_out_size(g, len(chans) - 1 + (1 if stem_stride == 2 else 0))
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(chans[-1] * s**3, out_dim), nn.GELU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.conv(x))


class AttributeHead(nn.Module):
    """Features ``[..., F]`` → dict of offset_mu/offset_logvar/scale_mu/scale_logvar ``[..., 3]``,
    t_logit ``[...]``."""

    def __init__(
        self,
        in_dim: int,
        hidden: int,
        glimpse_ratio: float,
        logvar_init: tuple[float, float] | None = None,
    ):
        super().__init__()
        self.mlp = MLP(in_dim, hidden, 13, layers=2)
        self.scale_center = logit(glimpse_ratio)
        if logvar_init is not None:  # (offset, scale) log-variance biases of the final layer
            last = [m for m in self.mlp.modules() if isinstance(m, nn.Linear)][-1]
            with torch.no_grad():
                last.bias[3:6] = logvar_init[0]
                last.bias[9:12] = logvar_init[1]

    def forward(self, h: torch.Tensor) -> dict[str, torch.Tensor]:
        o = self.mlp(h).float()
        return {
            "offset_mu": torch.tanh(o[..., 0:3]),
            "offset_logvar": o[..., 3:6],
            "scale_mu": self.scale_center + o[..., 6:9],
            "scale_logvar": o[..., 9:12],
            "t_logit": o[..., 12],
        }


class VolumeCNN(nn.Module):
    """``[B, C, D, H, W]`` → ``[B, out_dim]``: one stride-2 ConvBlock per level (``base·mults[i]`` channels),
    flatten, 2-layer MLP."""

    def __init__(
        self,
        in_ch: int,
        spatial_shape: tuple[int, int, int],
        base: int,
        mults: tuple[int, ...],
        hidden: int,
        out_dim: int,
    ):
        super().__init__()
        chans = [base * m for m in mults]
        layers: list[nn.Module] = []
        c = in_ch
        for ch in chans:
            layers.append(ConvBlock(c, ch, stride=2))
            c = ch
        self.conv = nn.Sequential(*layers)
        n = math.prod(conv_out_size(s, len(chans)) for s in spatial_shape)
        self.fc = nn.Sequential(nn.Flatten(), MLP(chans[-1] * n, hidden, out_dim, layers=2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.conv(x))


class _Block(nn.Module):
    """Pre-norm transformer block with RMSNorm."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.n1 = nn.RMSNorm(width)
        self.attn = nn.MultiheadAttention(width, heads, batch_first=True)
        self.n2 = nn.RMSNorm(width)
        self.mlp = MLP(width, 4 * width, width, layers=2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.n1(x)
        x = x + self.attn(h, h, h, need_weights=False)[0]
        return x + self.mlp(self.n2(x))


class InteractionEncoder(nn.Module):
    """Tokens: particles ``[z_p 3, z_s 3, z_t 1, z̄_f d_obj]`` and background ``z̄_bg [d_bg]`` → residuals.

    Returns ``(f_mu_res [B, M, d_obj], f_logvar [B, M, d_obj], bg_mu_res [B, d_bg], bg_logvar [B, d_bg])``.
    Permutation-equivariant over particles (no positional encoding). The residual means start at 0.
    """

    def __init__(self, d_obj: int, d_bg: int, width: int, layers: int, heads: int):
        super().__init__()
        self.p_in = nn.Linear(7 + d_obj, width)
        self.bg_in = nn.Linear(d_bg, width)
        self.bg_type = nn.Parameter(torch.zeros(width))
        self.blocks = nn.ModuleList([_Block(width, heads) for _ in range(layers)])
        self.norm = nn.RMSNorm(width)
        self.p_out = nn.Linear(width, 2 * d_obj)
        self.bg_out = nn.Linear(width, 2 * d_bg)
        for lin in (self.p_out, self.bg_out):
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)
        self.d_obj, self.d_bg = d_obj, d_bg

    def forward(self, z_p, z_s, z_t, f_bar, bg_bar):
        tok_p = self.p_in(torch.cat([z_p, z_s, z_t.unsqueeze(-1), f_bar], dim=-1))
        tok_bg = (self.bg_in(bg_bar) + self.bg_type).unsqueeze(1)
        x = torch.cat([tok_p, tok_bg], dim=1)
        for blk in self.blocks:
            x = blk(x)
        x = self.norm(x)
        p = self.p_out(x[:, :-1]).float()
        bg = self.bg_out(x[:, -1]).float()
        return p[..., : self.d_obj], p[..., self.d_obj :], bg[..., : self.d_bg], bg[..., self.d_bg :]
