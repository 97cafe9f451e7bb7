"""EquiDiff (voxel only): a C4-equivariant diffusion policy on RGB voxel grids.

- **Encoder** (:class:`C4VoxelEncoder`): lifting convolution + C4 group convolutions with 2x pooling, then a
  spatial mean -> features ``[B, C, 4]`` (one value per field and orientation). Rotating the input grid by
  90° about z shifts the orientation axis cyclically.
- **Denoiser** (:class:`EquiDiffPolicy.predict_noise`): the noise prediction is made exactly equivariant by
  evaluating one shared temporal network in each of the 4 orientation frames — frame ``k`` sees the
  features rolled by ``-k`` and the action/proprio vectors rotated by ``-k``·90° — and rotating each frame's
  output back before averaging: ``eps(r.obs, r.a) = r.eps(obs, a)`` for every rotation ``r`` in C4.
- **Diffusion**: DDPM with a cosine schedule, epsilon prediction, MSE loss, full ancestral sampling; one
  observation (the current voxel grid + proprio) conditions a window of ``H`` future actions, of which the
  first ``n_exe_steps`` are executed.
- **Normalisation**: per-dimension z-scoring, except that each rotating (x, y) pair gets zero mean and one
  shared scale (so normalisation commutes with the rotations); the proprio eef position is taken relative to
  the rotation centre.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn

from dlp3d.core.policies import BasePolicy, register_policy
from dlp3d.core.policies.fit import action_fit

from .configuration_equidiff import EquiDiffConfig, EquiDiffTrainConfig
from .group_conv import (
    C4FieldNorm,
    C4GroupConv3d,
    C4LiftingConv3d,
    orientation_features,
    rotate_xy,
)
from .windows import VoxelWindows

__all__ = ["C4VoxelEncoder", "EquivariantNormalizer", "EquiDiffPolicy", "cosine_beta_schedule"]


def cosine_beta_schedule(steps: int, s: float = 0.008) -> torch.Tensor:
    """Nichol & Dhariwal's cosine schedule, ``[steps]`` betas clipped to 0.999."""
    t = torch.linspace(0, steps, steps + 1, dtype=torch.float64)
    ac = torch.cos(((t / steps) + s) / (1 + s) * math.pi * 0.5) ** 2
    ac = ac / ac[0]
    return (1 - ac[1:] / ac[:-1]).clamp(0.0, 0.999)


class C4VoxelEncoder(nn.Module):
    """``[B, Cin, D, H, W]`` -> ``[B, enc_fields[-1], 4]`` C4-equivariant features."""

    def __init__(self, cfg: EquiDiffConfig):
        super().__init__()
        f = cfg.enc_fields
        layers: list[nn.Module] = [
            C4LiftingConv3d(cfg.in_channels, f[0], cfg.kernel),
            C4FieldNorm(f[0]),
            nn.ReLU(),
        ]
        for i in range(1, len(f)):
            layers += [
                nn.MaxPool3d(2),
                C4GroupConv3d(f[i - 1], f[i], cfg.kernel),
                C4FieldNorm(f[i]),
                nn.ReLU(),
                C4GroupConv3d(f[i], f[i], cfg.kernel),
                C4FieldNorm(f[i]),
                nn.ReLU(),
            ]
        self.net = nn.Sequential(*layers)
        self.downsample = cfg.downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 5:
            raise ValueError(f"C4VoxelEncoder: expected voxels [B, C, D, H, W], got shape {tuple(x.shape)}")
        if x.shape[-1] != x.shape[-2] or x.shape[-1] % self.downsample:
            raise ValueError(
                f"C4VoxelEncoder: the grid's H and W must be equal and divisible by {self.downsample} "
                f"(exact 90° rotations and pooling), got {tuple(x.shape[-3:])}"
            )
        return orientation_features(self.net(x))


class EquivariantNormalizer(nn.Module):
    """Per-dimension z-score; rotating (x, y) pairs get mean 0 and a shared RMS scale; ``offset`` is
    subtracted first (the rotation centre for positions)."""

    def __init__(self, dim: int, pairs: list[list[int]], offset: torch.Tensor | None = None):
        super().__init__()
        self.pairs = [tuple(p) for p in pairs]
        self.register_buffer("offset", torch.zeros(dim) if offset is None else offset.float())
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: torch.Tensor) -> EquivariantNormalizer:
        x = x.reshape(-1, x.shape[-1]).double() - self.offset.double()
        if not torch.isfinite(x).all():
            raise ValueError("EquivariantNormalizer.fit: data contains NaN/inf")
        mean, std = x.mean(0), x.std(0, unbiased=False)
        for i, j in self.pairs:
            rms = ((x[:, i] ** 2 + x[:, j] ** 2).mean() / 2).sqrt()
            mean[i] = mean[j] = 0.0
            std[i] = std[j] = rms
        std = torch.where(std < 1e-6, torch.ones_like(std), std)
        self.mean.copy_(mean.float())
        self.std.copy_(std.float())
        return self

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.offset - self.mean) / self.std

    def unnormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean + self.offset


def _sinusoidal(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    a = t.float()[:, None] * freqs[None]
    return F.pad(torch.cat([a.sin(), a.cos()], -1), (0, dim % 2))


class _CondResBlock1d(nn.Module):
    """Two 1-D convs with FiLM conditioning (Diffusion Policy style). ``x [B, C, H]``, ``c [B, cond]``."""

    def __init__(self, ch: int, cond: int, k: int):
        super().__init__()
        g = math.gcd(8, ch)
        self.c1 = nn.Sequential(nn.Conv1d(ch, ch, k, padding=k // 2), nn.GroupNorm(g, ch), nn.Mish())
        self.c2 = nn.Sequential(nn.Conv1d(ch, ch, k, padding=k // 2), nn.GroupNorm(g, ch), nn.Mish())
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond, 2 * ch))

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        scale, shift = self.film(c)[..., None].chunk(2, dim=1)
        return x + self.c2(self.c1(x) * (1 + scale) + shift)


class _FrameDenoiser(nn.Module):
    """The network run in each orientation frame: noisy actions ``[N, H, A]`` -> noise ``[N, H, A]``."""

    def __init__(self, cfg: EquiDiffConfig):
        super().__init__()
        feat = cfg.enc_fields[-1] * 4
        self.cond = nn.Sequential(
            nn.Linear(feat + cfg.proprio_dim + cfg.cond_dim, cfg.cond_dim),
            nn.Mish(),
            nn.Linear(cfg.cond_dim, cfg.cond_dim),
        )
        self.time = nn.Sequential(nn.Linear(cfg.cond_dim, cfg.cond_dim), nn.Mish())
        self.inp = nn.Conv1d(cfg.action_dim, cfg.hidden, 1)
        self.blocks = nn.ModuleList(
            _CondResBlock1d(cfg.hidden, cfg.cond_dim, cfg.kernel_t) for _ in range(cfg.n_blocks)
        )
        self.out = nn.Conv1d(cfg.hidden, cfg.action_dim, 1)
        self.cond_dim = cfg.cond_dim

    def forward(
        self, a: torch.Tensor, t: torch.Tensor, feat: torch.Tensor, proprio: torch.Tensor
    ) -> torch.Tensor:
        c = self.cond(torch.cat([feat, proprio, self.time(_sinusoidal(t, self.cond_dim))], -1))
        h = self.inp(a.transpose(1, 2))
        for blk in self.blocks:
            h = blk(h, c)
        return self.out(h).transpose(1, 2)


@register_policy
class EquiDiffPolicy(BasePolicy):
    """C4-equivariant diffusion policy on voxels. See the module docstring."""

    name = "equidiff"
    label = "EquiDiff"
    config_class = EquiDiffConfig
    train_config_class = EquiDiffTrainConfig
    windows_class = VoxelWindows
    compile_modules = ("encoder", "denoiser")

    def __init__(self, cfg: EquiDiffConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = C4VoxelEncoder(cfg)
        self.denoiser = _FrameDenoiser(cfg)
        self.ema = copy.deepcopy(nn.ModuleDict({"encoder": self.encoder, "denoiser": self.denoiser}))
        self.ema.requires_grad_(False)
        center = torch.zeros(cfg.proprio_dim)
        center[0], center[1] = cfg.rotation_center_xy
        self.action_norm = EquivariantNormalizer(cfg.action_dim, cfg.action_pairs)
        self.proprio_norm = EquivariantNormalizer(cfg.proprio_dim, cfg.proprio_pairs, center)
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))
        betas = cosine_beta_schedule(cfg.diffusion_steps)
        alphas = 1 - betas
        ac = torch.cumprod(alphas, 0)
        ac_prev = torch.cat([torch.ones(1, dtype=ac.dtype), ac[:-1]])
        for k, v in {
            "betas": betas,
            "sqrt_ac": ac.sqrt(),
            "sqrt_1m_ac": (1 - ac).sqrt(),
            "post_c0": betas * ac_prev.sqrt() / (1 - ac),
            "post_ct": (1 - ac_prev) * alphas.sqrt() / (1 - ac),
            "post_logvar": torch.log((betas * (1 - ac_prev) / (1 - ac)).clamp_min(1e-20)),
        }.items():
            self.register_buffer(k, v.float(), persistent=False)

    def live_modules(self) -> nn.ModuleDict:
        return nn.ModuleDict({"encoder": self.encoder, "denoiser": self.denoiser})

    def trainable_parameters(self):
        return self.live_modules().parameters()

    @torch.no_grad()
    def update_ema(self, decay: float) -> None:
        for pe, p in zip(self.ema.parameters(), self.live_modules().parameters()):
            pe.lerp_(p.detach(), 1.0 - decay)

    @torch.no_grad()
    def fit_normalizer(self, windows: VoxelWindows) -> None:
        """Action and proprio statistics over the windows' frames (one action per frame, no padding)."""
        self.action_norm.fit(windows.all_actions())
        self.proprio_norm.fit(windows.proprio)
        self.fitted.fill_(True)

    def predict_noise(
        self,
        a_t: torch.Tensor,
        t: torch.Tensor,
        feat: torch.Tensor,
        proprio: torch.Tensor,
        denoiser: nn.Module | None = None,
    ) -> torch.Tensor:
        """Equivariant noise prediction. ``a_t [B, H, A]`` and ``proprio [B, P]`` normalised,
        ``feat [B, C, 4]`` from the encoder, ``t [B]``. Returns ``[B, H, A]``."""
        net = denoiser or self.denoiser
        b = a_t.shape[0]
        cfg = self.cfg
        ks = torch.arange(4, device=a_t.device)
        # frame k: features rolled by -k (index 0 = orientation k), vectors rotated by -k
        idx = (torch.arange(4, device=a_t.device)[None] + ks[:, None]) % 4  # [4(k), 4]
        f = feat[:, :, idx].permute(2, 0, 1, 3).reshape(4 * b, -1)  # [4B, C*4]
        kk = ks.repeat_interleave(b)[:, None]  # [4B, 1]
        a = rotate_xy(a_t.repeat(4, 1, 1), -kk, tuple(map(tuple, cfg.action_pairs)))
        p = rotate_xy(proprio.repeat(4, 1), -kk[:, 0], tuple(map(tuple, cfg.proprio_pairs)))
        eps = net(a, t.repeat(4), f, p)
        eps = rotate_xy(eps.float(), kk, tuple(map(tuple, cfg.action_pairs)))
        return eps.view(4, b, *eps.shape[1:]).mean(0)

    def compute_loss(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """``batch``: ``voxels [B, C, D, H, W]`` (float in [0, 1] or uint8), ``proprio [B, P]``,
        ``action [B, H, A]`` (raw). Returns ``loss`` (epsilon MSE)."""
        if not bool(self.fitted):
            raise RuntimeError("EquiDiffPolicy: call fit_normalizer(windows) before training")
        vox = _voxels(batch["voxels"], self.cfg.in_channels)
        a0 = self.action_norm.normalize(batch["action"].float())
        p = self.proprio_norm.normalize(batch["proprio"].float())
        b = a0.shape[0]
        t = torch.randint(0, self.cfg.diffusion_steps, (b,), device=a0.device, generator=generator)
        noise = torch.randn(a0.shape, device=a0.device, generator=generator)
        a_t = self.sqrt_ac[t].view(b, 1, 1) * a0 + self.sqrt_1m_ac[t].view(b, 1, 1) * noise
        eps = self.predict_noise(a_t, t, self.encoder(vox), p)
        return {"loss": F.mse_loss(eps.float(), noise)}

    def predict_action(
        self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """``plan(obs["voxels"], obs["proprio"]) [B, H, A]``."""
        return self.plan(obs["voxels"], obs["proprio"], generator=generator)

    def action_fit(self, windows: VoxelWindows) -> dict:
        """:func:`dlp3d.core.policies.fit.action_fit` on voxel windows (plan from each sample's voxel grid
        and proprio; errors in this policy's normalised action units; reference: the windows' mean action)."""
        return action_fit(
            self,
            windows,
            observe=lambda b: {"voxels": b["voxels"], "proprio": b["proprio"]},
            normalize=self.action_norm.normalize,
            mean_action=windows.all_actions().float().mean(0),
        )

    @torch.no_grad()
    def plan(
        self,
        voxels: torch.Tensor,
        proprio: torch.Tensor,
        generator: torch.Generator | None = None,
        use_ema: bool = True,
    ) -> torch.Tensor:
        """Samples actions ``[B, H, A]`` (raw) for ``voxels [B, C, D, H, W]`` and ``proprio [B, P]``."""
        enc = self.ema["encoder"] if use_ema else self.encoder
        net = self.ema["denoiser"] if use_ema else self.denoiser
        vox = _voxels(voxels, self.cfg.in_channels)
        feat = enc(vox)
        p = self.proprio_norm.normalize(proprio.float())
        b = vox.shape[0]
        x = torch.randn((b, self.cfg.horizon, self.cfg.action_dim), device=vox.device, generator=generator)
        for step in reversed(range(self.cfg.diffusion_steps)):
            t = torch.full((b,), step, device=vox.device, dtype=torch.long)
            eps = self.predict_noise(x, t, feat, p, denoiser=net)
            x0 = (x - self.sqrt_1m_ac[step] * eps) / self.sqrt_ac[step]
            x0 = x0.clamp(
                -10, 10
            )  # numerical safety at the noisiest step; z-scored actions live in a few std
            x = self.post_c0[step] * x0 + self.post_ct[step] * x
            if step > 0:
                x = x + (0.5 * self.post_logvar[step]).exp() * torch.randn(
                    x.shape, device=x.device, generator=generator
                )
        return self.action_norm.unnormalize(x)


def _voxels(v: torch.Tensor, channels: int) -> torch.Tensor:
    if v.dim() != 5 or v.shape[1] != channels:
        raise ValueError(f"EquiDiff: expected voxels [B, {channels}, D, H, W], got {tuple(v.shape)}")
    v = v.float() / 255.0 if v.dtype == torch.uint8 else v.float()
    if not torch.isfinite(v).all():
        raise ValueError("EquiDiff: voxels contain NaN/inf")
    return v
