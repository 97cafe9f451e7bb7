"""EC-Diffuser on particle tokens: the PINT denoiser (AdaLN-Zero transformer) and the diffusion policy.

Token layout of the denoiser's sequence (``S = 2 + [G > 0] + M`` tokens per timestep)::

    [ language tokens (L, once) | for h in 0..H-1: action_h, proprio_h, background_h?, particle_h^1..M ]

- every token type has its own projection (Linear-GELU-Linear) and a learned type embedding; all particles
  share one projection and one type embedding and get **no index embedding**;
- one learned temporal embedding per timestep is shared by all tokens of that timestep;
- the diffusion-time embedding (sinusoidal -> MLP) is added to every token (language included);
- attention is full over all tokens (padded language positions masked out as keys), so the denoiser is
  permutation-equivariant over particles;
- DiT AdaLN-Zero blocks; the conditioning vector of a token is its timestep's action-token embedding plus the
  diffusion-time embedding (language tokens: the time embedding);
- one output head per token type; language tokens are dropped at the output.

The diffusion (:class:`ECDiffuserPolicy`) denoises the whole window ``[action, proprio, background?,
particles]`` jointly (x0 prediction, L1 loss, DDPM cosine schedule, T = 5), inpainting the current
observation (proprio, background, particles of slot 0) at every denoising step. The denoised future particles
are the policy's "imagined plan".
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from dlp3d.core.policies import BasePolicy, register_policy

from .configuration_ec_diffuser import ECDiffuserConfig, PolicyTrainConfig
from .normalization import TokenNormalizer
from .windows import WindowSampler

__all__ = [
    "PINTDenoiser",
    "AdaLNZeroBlock",
    "ECDiffuserPolicy",
    "Plan",
    "cosine_beta_schedule",
    "OBS_STREAMS",
]

#: streams of slot 0 that are the observation (inpainted); the action is never observed
OBS_STREAMS = ("proprio", "bg", "particles")


def cosine_beta_schedule(steps: int, s: float = 0.008) -> torch.Tensor:
    """Nichol & Dhariwal's cosine schedule: ``[steps]`` betas (float64), clipped to at most 0.999."""
    t = torch.linspace(0, steps, steps + 1, dtype=torch.float64)
    ac = torch.cos(((t / steps) + s) / (1 + s) * math.pi * 0.5) ** 2
    ac = ac / ac[0]
    return (1 - ac[1:] / ac[:-1]).clamp(0.0, 0.999)


def sinusoidal_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """``[B]`` integer/float times -> ``[B, dim]`` sinusoidal features."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([args.sin(), args.cos()], dim=-1)
    return F.pad(emb, (0, dim % 2))


def _token_mlp(d_in: int, d: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d), nn.GELU(), nn.Linear(d, d))


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class AdaLNZeroBlock(nn.Module):
    """DiT block with adaptive LayerNorm-Zero: per-token shift/scale/gate from a conditioning vector.

    ``x [B, N, D]`` with ``c [B, N, D]`` (one conditioning vector per token), or ``x [B, H, S, D]`` with
    ``c [B, H, 1, D]`` (one vector per timestep, broadcast over its S tokens: the modulation is computed once
    per timestep and never materialised per token); ``key_mask [B, N]`` bool (True = may be attended to) or
    None. Attention is over all tokens either way. The modulation layer is zero-initialised: each block starts
    as the identity.
    """

    def __init__(self, d: int, n_heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.n_heads = n_heads
        self.dropout = dropout
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        hidden = int(d * mlp_ratio)
        self.mlp = nn.Sequential(
            nn.Linear(d, hidden), nn.GELU(approximate="tanh"), nn.Dropout(dropout), nn.Linear(hidden, d)
        )
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 6 * d))
        nn.init.zeros_(self.ada[-1].weight)
        nn.init.zeros_(self.ada[-1].bias)

    def attention(self, x: torch.Tensor, key_mask: torch.Tensor | None) -> torch.Tensor:
        """Full self-attention over all tokens of ``x [B, ..., D]`` (leading token axes flattened)."""
        shape = x.shape
        b, d = shape[0], shape[-1]
        x = x.reshape(b, -1, d)
        n = x.shape[1]
        q, k, v = self.qkv(x).view(b, n, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0
        )
        return self.proj(y.transpose(1, 2).reshape(b, n, d)).view(shape)

    def forward(
        self,
        x: torch.Tensor,
        c: torch.Tensor,
        key_mask: torch.Tensor | None = None,
        index: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``c`` is ``[B, N, D]`` / ``[B, H, 1, D]`` (see the class) or, with ``index [N]``, ``[B, U, D]``
        distinct conditioning vectors and the unit of each token of ``x [B, N, D]`` (the modulation is
        computed once per unit, then gathered per token)."""
        mod = self.ada(c)
        if index is not None:
            mod = mod[:, index]
        sh1, sc1, g1, sh2, sc2, g2 = mod.chunk(6, dim=-1)
        x = x + g1 * self.attention(_modulate(self.norm1(x), sh1, sc1), key_mask)
        return x + g2 * self.mlp(_modulate(self.norm2(x), sh2, sc2))


class PINTDenoiser(nn.Module):
    """Entity-centric denoiser: predicts the clean window x0 from a noisy one.

    Inputs (normalised): ``x["action"] [B, H, A]``, ``x["proprio"] [B, H, P]``, ``x["bg"] [B, H, G]`` (if
    G > 0), ``x["particles"] [B, H, M, F]``; ``t [B]`` diffusion step; optional ``lang [B, L, language_dim]``
    with ``lang_mask [B, L]`` (True = real token). Returns the same dict layout (x0 estimate).
    """

    def __init__(self, cfg: ECDiffuserConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.hidden_dim
        self.streams = ["action"] + (["proprio"] if cfg.proprio_dim else []) + (["bg"] if cfg.bg_dim else [])
        widths = {
            "action": cfg.action_dim,
            "proprio": cfg.proprio_dim,
            "bg": cfg.bg_dim,
            "particles": cfg.particle_dim,
        }
        self.proj = nn.ModuleDict({k: _token_mlp(widths[k], d) for k in self.streams + ["particles"]})
        self.type_emb = nn.ParameterDict(
            {k: nn.Parameter(torch.zeros(d)) for k in self.streams + ["particles"]}
        )
        self.temporal_emb = nn.Parameter(torch.zeros(cfg.horizon, d))
        self.time_mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
        if cfg.language_dim:
            self.lang_proj = _token_mlp(cfg.language_dim, d)
            self.lang_type_emb = nn.Parameter(torch.zeros(d))
        self.blocks = nn.ModuleList(
            AdaLNZeroBlock(d, cfg.n_heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.n_layers)
        )
        self.final_norm = nn.LayerNorm(d, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(d, 2 * d))
        self.heads = nn.ModuleDict({k: nn.Linear(d, widths[k]) for k in self.streams + ["particles"]})
        for p in (*self.type_emb.values(), self.temporal_emb):
            nn.init.normal_(p, std=0.02)
        if cfg.language_dim:
            nn.init.normal_(self.lang_type_emb, std=0.02)
        for m in (self.final_ada[-1], *self.heads.values()):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    def forward(
        self,
        x: dict[str, torch.Tensor],
        t: torch.Tensor,
        lang: torch.Tensor | None = None,
        lang_mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        parts = x["particles"]
        b, h, m, _ = parts.shape
        if h > cfg.horizon:
            raise ValueError(
                f"PINTDenoiser: window of {h} slots exceeds the configured horizon {cfg.horizon}"
            )
        temb = self.time_mlp(sinusoidal_embedding(t, cfg.hidden_dim))  # [B, D]
        tokens = [(self.proj[k](x[k]) + self.type_emb[k])[:, :, None] for k in self.streams] + [
            self.proj["particles"](parts) + self.type_emb["particles"]
        ]
        seq = torch.cat(tokens, dim=2)  # [B, H, S, D]
        s = seq.shape[2]
        seq = seq + self.temporal_emb[:h][None, :, None] + temb[:, None, None]
        # conditioning: the timestep's action-token embedding + the diffusion-time embedding, shared by all S
        # tokens of the timestep -> computed per timestep ("unit") and broadcast over its tokens
        cond = self.proj["action"](x["action"]) + temb[:, None]  # [B, H, D]
        if cfg.language_dim:  # the language tokens form unit 0: each token's unit is gathered
            if lang is None:
                raise ValueError("PINTDenoiser: this policy is language conditioned; pass lang and lang_mask")
            if lang.shape[-1] != cfg.language_dim:
                raise ValueError(
                    f"PINTDenoiser: lang has width {lang.shape[-1]}, expected language_dim={cfg.language_dim}"
                )
            n_lang = lang.shape[1]
            if lang_mask is None:
                lang_mask = torch.ones(b, n_lang, dtype=torch.bool, device=lang.device)
            ltok = self.lang_proj(lang) + self.lang_type_emb + temb[:, None]
            seq = torch.cat([ltok, seq.reshape(b, h * s, -1)], dim=1)
            cond = torch.cat([temb[:, None], cond], dim=1)  # unit 0: language tokens (time embedding only)
            index = torch.arange(1, h + 1, device=seq.device).repeat_interleave(s)  # [H * S]
            index = torch.cat([torch.zeros(n_lang, dtype=torch.long, device=seq.device), index])
            key_mask = torch.cat(
                [lang_mask.bool(), torch.ones(b, h * s, dtype=torch.bool, device=seq.device)], 1
            )
            for blk in self.blocks:
                seq = blk(seq, cond, key_mask, index)
            shift, scale = self.final_ada(cond)[:, index].chunk(2, dim=-1)
            out = _modulate(self.final_norm(seq), shift, scale)[:, n_lang:].reshape(b, h, s, -1)
        else:  # one unit per timestep: [B, H, S, D] tokens, [B, H, 1, D] conditioning broadcast over S
            if lang is not None:
                raise ValueError("PINTDenoiser: got language tokens but the policy has language_dim=0")
            cond = cond[:, :, None]
            for blk in self.blocks:
                seq = blk(seq, cond)
            shift, scale = self.final_ada(cond).chunk(2, dim=-1)
            out = _modulate(self.final_norm(seq), shift, scale)
        res = {k: self.heads[k](out[:, :, i]) for i, k in enumerate(self.streams)}
        res["particles"] = self.heads["particles"](out[:, :, len(self.streams) :])
        return res


@dataclass
class Plan:
    """One denoised window, unnormalised. ``actions [B, H, A]`` (execute ``actions[:, :exe]``),
    ``proprio [B, H, P]`` or None, ``bg [B, H, G]`` or None, ``particles [B, H, M, F]`` (the imagined future
    particle states; slot 0 is the observation)."""

    actions: torch.Tensor
    proprio: torch.Tensor | None
    bg: torch.Tensor | None
    particles: torch.Tensor


@register_policy
class ECDiffuserPolicy(BasePolicy):
    """Diffusion policy over particle-token windows: normaliser + denoiser + EMA denoiser + DDPM schedule."""

    name = "ec-diffuser"
    label = "EC-Diffuser"
    config_class = ECDiffuserConfig
    train_config_class = PolicyTrainConfig
    windows_class = WindowSampler
    compile_modules = ("denoiser",)

    def __init__(self, cfg: ECDiffuserConfig):
        super().__init__()
        self.cfg = cfg
        self.normalizer = TokenNormalizer(
            {
                "action": cfg.action_dim,
                "proprio": cfg.proprio_dim,
                "bg": cfg.bg_dim,
                "particles": cfg.particle_dim,
            }
        )
        self.denoiser = PINTDenoiser(cfg)
        self.ema = copy.deepcopy(self.denoiser).requires_grad_(False)
        betas = cosine_beta_schedule(cfg.diffusion_steps)
        alphas = 1.0 - betas
        ac = torch.cumprod(alphas, 0)
        ac_prev = torch.cat([torch.ones(1, dtype=ac.dtype), ac[:-1]])
        buf = {
            "betas": betas,
            "sqrt_ac": ac.sqrt(),
            "sqrt_1m_ac": (1 - ac).sqrt(),
            # q(x_{t-1} | x_t, x0) = N(c0 * x0 + ct * x_t, var)
            "post_c0": betas * ac_prev.sqrt() / (1 - ac),
            "post_ct": (1 - ac_prev) * alphas.sqrt() / (1 - ac),
            "post_logvar": torch.log((betas * (1 - ac_prev) / (1 - ac)).clamp_min(1e-20)),
        }
        for k, v in buf.items():
            self.register_buffer(k, v.float(), persistent=False)
        self.streams = (
            ["action", "particles"]
            + (["proprio"] if cfg.proprio_dim else [])
            + (["bg"] if cfg.bg_dim else [])
        )

    # ----------------------------------------------------------------------------------------------- helpers
    def _check_window(self, w: dict[str, torch.Tensor]) -> None:
        cfg = self.cfg
        want = {
            "action": cfg.action_dim,
            "proprio": cfg.proprio_dim,
            "bg": cfg.bg_dim,
            "particles": cfg.particle_dim,
        }
        for k in self.streams:
            if k not in w:
                raise KeyError(f"ECDiffuserPolicy: batch has no {k!r} stream (have {sorted(w)})")
            if w[k].shape[-1] != want[k]:
                raise ValueError(f"ECDiffuserPolicy: {k!r} has width {w[k].shape[-1]}, expected {want[k]}")
            if not torch.isfinite(w[k]).all():
                raise ValueError(f"ECDiffuserPolicy: {k!r} contains NaN/inf")

    def _inpaint(self, x: dict[str, torch.Tensor], obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Overwrites the observation streams of slot 0 with ``obs`` (normalised, without the H axis)."""
        out = dict(x)
        for k in OBS_STREAMS:
            if k in obs and k in x:
                out[k] = torch.cat([obs[k][:, None].to(x[k].dtype), x[k][:, 1:]], dim=1)
        return out

    def loss_weights(self, x: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per-entry L1 weights: ``action_weight`` on actions (every slot, or only a_0 with
        ``action_weight_slots="first"``), 1 elsewhere, 0 on the inpainted slot 0."""
        w = {}
        for k, v in x.items():
            wk = torch.full_like(v[:1], self.cfg.action_weight if k == "action" else 1.0)
            if k == "action" and self.cfg.action_weight_slots == "first":
                wk[:, 1:] = 1.0
            if k in OBS_STREAMS:
                wk[:, 0] = 0.0
            w[k] = wk
        return w

    @torch.no_grad()
    def update_ema(self, decay: float) -> None:
        """``ema <- decay * ema + (1 - decay) * live`` (decay 0 copies the live weights)."""
        for pe, p in zip(self.ema.parameters(), self.denoiser.parameters()):
            pe.lerp_(p.detach(), 1.0 - decay)

    def trainable_parameters(self):
        return self.denoiser.parameters()

    def fit_normalizer(self, windows: WindowSampler) -> None:
        """Per-stream statistics of the windows' (unpadded) episodes."""
        self.normalizer.fit(windows.episodes())

    def action_fit(self, windows: WindowSampler) -> dict:
        """:func:`~dlp3d.policy.ec_diffuser.evaluation.action_fit` with its defaults."""
        from .evaluation import action_fit  # evaluation imports this module

        return action_fit(self, windows)

    # ------------------------------------------------------------------------------------------------ train
    def compute_loss(
        self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Diffusion loss on a batch of raw (unnormalised) windows.

        ``batch``: ``action [B, H, A]``, ``particles [B, H, M, F]``, ``proprio [B, H, P]``, ``bg [B, H, G]``,
        optional ``lang [B, L, Dl]`` + ``lang_mask [B, L]``. Returns ``loss`` (weighted L1, scalar) and the
        unweighted L1 of every stream over its denoised entries (``l1_action``, ...).
        """
        if not bool(self.normalizer.fitted):
            raise RuntimeError("ECDiffuserPolicy: fit the normaliser (policy.fit_normalizer(windows)) first")
        self._check_window(batch)
        x0 = self.normalizer.normalize_all({k: batch[k] for k in self.streams})
        b = x0["action"].shape[0]
        dev = x0["action"].device
        t = torch.randint(0, self.cfg.diffusion_steps, (b,), device=dev, generator=generator)
        xt = {}
        for k, v in x0.items():
            shape = (b,) + (1,) * (v.dim() - 1)
            noise = torch.randn(v.shape, device=dev, generator=generator)
            xt[k] = self.sqrt_ac[t].view(shape) * v + self.sqrt_1m_ac[t].view(shape) * noise
        xt = self._inpaint(xt, {k: x0[k][:, 0] for k in OBS_STREAMS if k in x0})
        pred = self.denoiser(xt, t, batch.get("lang"), batch.get("lang_mask"))
        weights = self.loss_weights(x0)
        total = 0.0
        n = 0
        out: dict[str, torch.Tensor] = {}
        for k in x0:
            err = (pred[k].float() - x0[k]).abs()
            total = total + (err * weights[k]).sum()
            n += err.numel()
            denoised = err[:, 1:] if k in OBS_STREAMS else err
            out[f"l1_{k}"] = denoised.mean().detach()
        out["loss"] = total / n
        return out

    # ------------------------------------------------------------------------------------------------- plan
    def normalize_obs(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: self.normalizer.normalize(k, obs[k]) for k in OBS_STREAMS if k in self.streams}

    def predict_action(
        self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """``plan(obs, obs["lang"], obs["lang_mask"]).actions [B, H, A]`` (language keys optional)."""
        return self.plan(obs, obs.get("lang"), obs.get("lang_mask"), generator=generator).actions

    @torch.no_grad()
    def plan(
        self,
        obs: dict[str, torch.Tensor],
        lang: torch.Tensor | None = None,
        lang_mask: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        use_ema: bool = True,
    ) -> Plan:
        """Samples a window by full ancestral DDPM sampling, inpainting ``obs`` at every step.

        ``obs``: ``particles [B, M, F]``, ``proprio [B, P]``, ``bg [B, G]`` (raw). Returns a :class:`Plan`.
        """
        cfg = self.cfg
        for k in OBS_STREAMS:
            if k in self.streams and k not in obs:
                raise KeyError(f"ECDiffuserPolicy.plan: observation has no {k!r} (have {sorted(obs)})")
        net = self.ema if use_ema else self.denoiser
        o = self.normalize_obs(obs)
        parts = o["particles"]
        b, m = parts.shape[:2]
        dev = parts.device
        shapes = {
            "action": (b, cfg.horizon, cfg.action_dim),
            "particles": (b, cfg.horizon, m, cfg.particle_dim),
            "proprio": (b, cfg.horizon, cfg.proprio_dim),
            "bg": (b, cfg.horizon, cfg.bg_dim),
        }
        x = {k: torch.randn(shapes[k], device=dev, generator=generator) for k in self.streams}
        if cfg.language_dim and lang is not None and lang.shape[0] != b:
            lang = lang.expand(b, *lang.shape[1:])
            lang_mask = None if lang_mask is None else lang_mask.expand(b, -1)
        for step in reversed(range(cfg.diffusion_steps)):
            x = self._inpaint(x, o)
            t = torch.full((b,), step, device=dev, dtype=torch.long)
            x0 = net(x, t, lang, lang_mask)
            for k in self.streams:
                mean = self.post_c0[step] * x0[k].float() + self.post_ct[step] * x[k]
                if step > 0:
                    noise = torch.randn(x[k].shape, device=dev, generator=generator)
                    mean = mean + (0.5 * self.post_logvar[step]).exp() * noise
                x[k] = mean
        x = self._inpaint(x, o)
        raw = self.normalizer.unnormalize_all(x)
        return Plan(
            actions=raw["action"], proprio=raw.get("proprio"), bg=raw.get("bg"), particles=raw["particles"]
        )
