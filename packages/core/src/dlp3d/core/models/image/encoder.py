"""Posterior (encoder) modules of the image particle models.

- :class:`AttributeEncoder`: a glimpse CNN over all K proposals' glimpses → Gaussian position offset
  (μ = tanh, log σ²), Gaussian scale in logit space around ``logit(0.75 · glimpse_ratio)``, Beta transparency.
- :func:`select_particles`: keeps the M most certain proposals (smallest proposal variance + offset variance),
  with optional Gumbel-top-M exploration during training.
- :class:`GlimpseEncoder`: appearance encoder on the glimpse at the posterior position/scale → z̄_f.
- :class:`BackgroundEncoder`: CNN on the image with the active particles' boxes masked out → z̄_bg.
- :class:`InteractionEncoder`: a transformer over particle tokens, the background token and a learned global
  token → composition order z_c (μ, log σ²) and residual appearance/background latents Δz_f, Δz_bg
  (μ, log σ²).
All appearance features before the interaction encoder are deterministic (paper appendix, 3D-DLP-D encoder).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .nets import DownCNN, mlp

__all__ = [
    "glimpse_contrast",
    "centre_mean",
    "AttributeEncoder",
    "select_particles",
    "GlimpseEncoder",
    "BackgroundEncoder",
    "InteractionEncoder",
]

_CONC_LOG_MIN, _CONC_LOG_MAX = math.log(1e-2), math.log(1e2)


class AttributeEncoder(nn.Module):
    """Glimpses ``[N, C, g, g]`` → dict of attribute posterior parameters, each ``[N, ·]``.

    offset_mu ``[N, 2]`` (tanh, normalised image units), offset_logvar ``[N, 2]``, scale_mu ``[N, 2]``
    (logit space), scale_logvar ``[N, 2]``, t_a / t_b ``[N]`` (Beta concentrations in [0.01, 100]).
    """

    def __init__(
        self,
        in_channels: int,
        glimpse: int,
        widths: list[int],
        hidden: int,
        glimpse_ratio: float,
        offset_std: float,
        scale_std: float,
    ):
        super().__init__()
        self.cnn = DownCNN(in_channels, widths, glimpse, first_stride=2)
        self.head = mlp(self.cnn.out_features, hidden, 10)
        r = 0.75 * glimpse_ratio
        self.scale_centre = math.log(r / (1.0 - r))
        last = self.head[-1]
        nn.init.normal_(last.weight, std=1e-3)
        with torch.no_grad():
            last.bias.zero_()
            last.bias[2:4] = 2.0 * math.log(offset_std)  # start at the prior's spread
            last.bias[6:8] = 2.0 * math.log(scale_std)

    def forward(self, glimpses: torch.Tensor) -> dict[str, torch.Tensor]:
        h = self.head(self.cnn(glimpses)).float()
        log_ab = h[:, 8:10].clamp(_CONC_LOG_MIN, _CONC_LOG_MAX).exp()
        return {
            "offset_mu": torch.tanh(h[:, 0:2]),
            "offset_logvar": h[:, 2:4],
            "scale_mu": self.scale_centre + h[:, 4:6],
            "scale_logvar": h[:, 6:8],
            "t_a": log_ab[:, 0],
            "t_b": log_ab[:, 1],
        }


def glimpse_contrast(glimpses: torch.Tensor, channels: int = 3) -> torch.Tensor:
    """``[B, K]``: centre-surround contrast of each proposal's glimpse ``[B, K, C, g, g]`` over its first
    ``channels`` (RGB) channels — the mean squared distance of the central (g/2)² pixels to the mean colour of
    the ring around them, plus 1e-4. A small object at the proposal stands out (a cube on the table); a
    uniform region does not, however dark or large (the wall, the floor)."""
    rgb = glimpses[:, :, :channels].float()
    centre = torch.zeros_like(rgb[:, :, :1])
    centre[_centre(glimpses)] = 1.0
    ring = (rgb * (1.0 - centre)).sum((-2, -1)) / (1.0 - centre).sum((-2, -1)).clamp_min(1.0)  # [B, K, c]
    d = (rgb[_centre(glimpses)] - ring[..., None, None]).pow(2).sum(2)
    return d.mean((-2, -1)) + 1e-4


def _centre(glimpses: torch.Tensor) -> tuple:
    """Index of the central (g/2)² pixels of glimpses ``[..., g, g]``."""
    g = glimpses.shape[-1]
    return (..., slice(g // 4, g - g // 4), slice(g // 4, g - g // 4))


def centre_mean(glimpses: torch.Tensor) -> torch.Tensor:
    """``[B, K]``: mean over the channels and the central (g/2)² pixels of glimpses ``[B, K, C, g, g]``."""
    return glimpses[_centre(glimpses)].float().mean((-3, -2, -1))


def select_particles(
    proposal_var: torch.Tensor,
    offset_logvar: torch.Tensor,
    m: int,
    temperature: float = 0.0,
    generator: torch.Generator | None = None,
    offset_weight: float = 1.0,
    saliency: torch.Tensor | None = None,
    saliency_weight: float = 0.0,
) -> torch.Tensor:
    """Indices ``[B, M]`` of the M proposals with the smallest uncertainty
    u = Σ_axes (var_prop + w·exp(offset_logvar)), w = ``offset_weight``.

    ``saliency [B, K]`` (> 0: a glimpse contrast or a background residual) with ``saliency_weight`` c > 0: the
    score −log u gains c·log(saliency_k / mean_k saliency), so a proposal is kept as if its uncertainty were
    u / (relative saliency)^c.

    proposal_var, offset_logvar ``[B, K, 2]``. Hard selection (no gradient); ties broken by proposal index,
    and the selected indices are returned in increasing uncertainty (most certain first).

    temperature τ > 0 (training only): Gumbel-top-M, i.e. the M largest of −log u + τ·g with g ~ Gumbel(0, 1)
    i.i.d. — M proposals drawn without replacement with probabilities ∝ u^(−1/τ). τ = 0 is the deterministic
    rule. Without this exploration the offset variances are trained only for proposals that are already
    selected, so the first selection is self-reinforcing (docs/EVALUATION.md, 3D-DLP-D).
    """
    u = proposal_var.detach().float().sum(-1)
    if offset_weight:
        u = u + offset_weight * offset_logvar.detach().float().exp().sum(-1)
    score = -torch.log(u.clamp_min(1e-12))
    if saliency is not None and saliency_weight > 0:
        sal = saliency.detach().float()
        rel = sal / sal.mean(1, keepdim=True).clamp_min(1e-12)
        score = score + saliency_weight * torch.log(rel.clamp_min(1e-6))
    if temperature > 0:
        e = torch.empty_like(score).exponential_(generator=generator)  # −log(Exp(1)) ~ Gumbel(0, 1)
        score = score - temperature * torch.log(e)
    return torch.topk(score, m, dim=1, largest=True, sorted=True).indices


class GlimpseEncoder(nn.Module):
    """Appearance encoder: glimpses ``[N, C, g, g]`` → deterministic features ``[N, d]``."""

    def __init__(self, in_channels: int, glimpse: int, widths: list[int], hidden: int, d: int):
        super().__init__()
        self.cnn = DownCNN(in_channels, widths, glimpse, first_stride=2)
        self.head = mlp(self.cnn.out_features, hidden, d)

    def forward(self, glimpses: torch.Tensor) -> torch.Tensor:
        return self.head(self.cnn(glimpses))


class BackgroundEncoder(nn.Module):
    """Masked background encoder: ``(x [B, C, H, W], keep [B, 1, H, W]) → [B, d]``.

    The CNN sees ``[x · keep, keep]`` (the keep mask as an extra channel, so a masked pixel is distinguishable
    from a black one). One stride-2 stage per width.
    """

    def __init__(self, in_channels: int, size: int, widths: list[int], hidden: int, d: int):
        super().__init__()
        self.cnn = DownCNN(in_channels + 1, widths, size, first_stride=2)
        self.head = mlp(self.cnn.out_features, hidden, d)

    def forward(self, x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        return self.head(self.cnn(torch.cat([x * keep, keep], 1)))


class InteractionEncoder(nn.Module):
    """Transformer over ``[global token, background token, M particle tokens]`` (no positional/index
    embedding: equivariant to the order of the particles).

    particle_in ``[B, M, d_p]`` (z_p, z_s, z_t, z̄_f), bg_in ``[B, d_b]`` (z̄_bg). Returns
    ``z_c_mu, z_c_logvar [B, M]``, ``df_mu, df_logvar [B, M, d_f]``, ``dbg_mu, dbg_logvar [B, d_bg]``.
    """

    def __init__(
        self,
        d_particle_in: int,
        d_bg_in: int,
        d_f: int,
        d_bg: int,
        width: int,
        layers: int,
        heads: int,
        hidden: int,
    ):
        super().__init__()
        self.d_f, self.d_bg = d_f, d_bg
        self.particle_proj = mlp(d_particle_in, hidden, width)
        self.bg_proj = mlp(d_bg_in, hidden, width)
        self.type_emb = nn.Parameter(torch.zeros(3, width))  # global, background, particle
        self.global_token = nn.Parameter(torch.randn(width) * 0.02)
        layer = nn.TransformerEncoderLayer(
            width,
            heads,
            dim_feedforward=2 * width,
            dropout=0.0,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.transformer = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)
        self.particle_head = nn.Linear(width, 2 + 2 * d_f)
        self.bg_head = nn.Linear(width, 2 * d_bg)
        for head in (self.particle_head, self.bg_head):
            nn.init.normal_(head.weight, std=1e-3)
            nn.init.zeros_(head.bias)  # z_c starts at its prior N(0, 1)
        with torch.no_grad():  # residual latents start small and nearly deterministic
            self.particle_head.bias[2 + self.d_f :] = -4.0
            self.bg_head.bias[self.d_bg :] = -4.0

    def forward(self, particle_in: torch.Tensor, bg_in: torch.Tensor) -> dict[str, torch.Tensor]:
        b, m, _ = particle_in.shape
        tp = self.particle_proj(particle_in) + self.type_emb[2]
        tb = (self.bg_proj(bg_in) + self.type_emb[1])[:, None]
        tg = (self.global_token + self.type_emb[0]).expand(b, 1, -1)
        h = self.norm(self.transformer(torch.cat([tg, tb, tp], 1)))
        hp = self.particle_head(h[:, 2:]).float()
        hb = self.bg_head(h[:, 1]).float()
        d = self.d_f
        return {
            "z_c_mu": hp[..., 0],
            "z_c_logvar": hp[..., 1],
            "df_mu": hp[..., 2 : 2 + d],
            "df_logvar": hp[..., 2 + d :],
            "dbg_mu": hb[:, : self.d_bg],
            "dbg_logvar": hb[:, self.d_bg :],
        }
