"""SLATE (Singh et al., 2022) on 4-channel RGB-D images.

Shapes: ``x [B, 4, H, W]``; tokens on a grid ``h × w = H/f × W/f`` (``f = dvae_downsampling``), ``L = h·w``.

1. dVAE: ``logits [B, V, h, w]`` (log-softmax over the ``V = vocab_size`` codes); training decodes the
   Gumbel-softmax relaxation ``z_soft`` (temperature annealed ``tau_start → tau_final``); the tokens
   ``z = argmax logits`` ``[B, L]`` are the transformer's targets (no gradient into the dVAE from them).
2. Token embeddings ``dictionary(z) + pos`` ``[B, L, d_model]`` → slot attention (Gaussian initial slots
   with learned mean/σ, as SLATE) → ``slots [B, K, slot_dim]``.
3. Autoregressive transformer decoder: input ``[BOS, z_1 … z_{L-1}]`` (+ positions), causal self-attention,
   cross-attention to the projected slots; predicts ``z`` (cross-entropy).

``reconstruct()`` greedily decodes the tokens one by one from the slots, then decodes them with the dVAE
decoder; the entity masks are the last decoder layer's cross-attention weights over slots ``[B, K, h, w]``
(they sum to 1 over slots), upsampled to ``H × W``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from dlp3d.baselines.common.losses import rgbd_loss, valid_mask
from dlp3d.baselines.common.modality import check_input
from dlp3d.baselines.common.slots import SlotAttention
from dlp3d.baselines.common.views import fold_views, unfold_views
from dlp3d.baselines.savi.modeling_savi import mask_centroids
from dlp3d.baselines.slate.configuration_slate import SLATEConfig
from dlp3d.core.data.modality import modality_of
from dlp3d.core.models.base import ReconOutput

__all__ = ["SLATEModel", "DiscreteVAE", "build_slate"]


def _conv_relu(c_in: int, c_out: int, k: int, stride: int = 1, padding: int = 0) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride=stride, padding=padding), nn.ReLU())


class DiscreteVAE(nn.Module):
    """SLATE's dVAE. ``encode(x [B, 4, H, W]) -> log-probabilities [B, V, H/f, W/f]``;
    ``decode(z [B, V, H/f, W/f]) -> RGB-D [B, 4, H, W]`` in [0, 1] (``z`` one-hot or relaxed)."""

    def __init__(self, vocab_size: int, channels: int, downsampling: int):
        super().__init__()
        c = channels
        self.vocab_size, self.downsampling = vocab_size, downsampling
        self.encoder = nn.Sequential(
            _conv_relu(4, c, downsampling, stride=downsampling),
            *[_conv_relu(c, c, 1) for _ in range(4)],
            nn.Conv2d(c, vocab_size, 1),
        )
        dec: list[nn.Module] = [_conv_relu(vocab_size, c, 1), _conv_relu(c, c, 3, padding=1)]
        for _ in range(int(math.log2(downsampling))):
            dec += [
                _conv_relu(c, c, 1),
                _conv_relu(c, c * 4, 1),
                nn.PixelShuffle(2),
                _conv_relu(c, c, 3, padding=1),
            ]
        dec.append(nn.Conv2d(c, 4, 1))
        self.decoder = nn.Sequential(*dec)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return F.log_softmax(self.encoder(x).float(), dim=1)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.decoder(z))


class _DecoderBlock(nn.Module):
    """Pre-norm transformer decoder block that also returns its cross-attention weights ``[B, L, K]``."""

    def __init__(self, d: int, heads: int, dropout: float):
        super().__init__()
        self.ln1, self.ln2, self.ln3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d), nn.Dropout(dropout))
        self.drop = nn.Dropout(dropout)

    def forward(
        self, x: torch.Tensor, mem: torch.Tensor, causal: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.ln1(x)
        x = x + self.drop(self.self_attn(h, h, h, attn_mask=causal, need_weights=False)[0])
        h = self.ln2(x)
        a, w = self.cross_attn(h, mem, mem, need_weights=True, average_attn_weights=True)
        x = x + self.drop(a)
        return x + self.mlp(self.ln3(x)), w

    def step(
        self, x: torch.Tensor, mem: torch.Tensor, cache: list[torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Incremental decoding of one new position ``x [B, 1, d]``; ``cache`` holds the normalised inputs of
        the earlier positions (appended to here). Identical to :meth:`forward` on the full causal sequence."""
        h = self.ln1(x)
        cache.append(h)
        past = torch.cat(cache, 1)
        x = x + self.drop(self.self_attn(h, past, past, need_weights=False)[0])
        h = self.ln2(x)
        a, w = self.cross_attn(h, mem, mem, need_weights=True, average_attn_weights=True)
        x = x + self.drop(a)
        return x + self.mlp(self.ln3(x)), w


class SLATEModel(nn.Module):
    config_class = SLATEConfig

    def __init__(self, cfg: SLATEConfig, image_size: tuple[int, int]):
        super().__init__()
        self.cfg = cfg
        f = cfg.dvae_downsampling
        if len(image_size) != 2 or image_size[0] % f or image_size[1] % f:
            raise ValueError(
                f"SLATE image size {tuple(image_size)} must be two sides divisible by dvae_downsampling={f}"
            )
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.token_grid = (self.image_size[0] // f, self.image_size[1] // f)
        n_tokens = self.token_grid[0] * self.token_grid[1]
        d = cfg.d_model
        self.dvae = DiscreteVAE(cfg.vocab_size, cfg.dvae_channels, f)
        self.dictionary = nn.Embedding(cfg.vocab_size + 1, d)  # index vocab_size = BOS
        self.pos = nn.Parameter(torch.zeros(1, n_tokens + 1, d))
        nn.init.trunc_normal_(self.pos, std=0.02)
        self.emb_drop = nn.Dropout(cfg.dropout)
        self.slot_mu = nn.Parameter(torch.zeros(1, 1, cfg.slot_dim))
        self.slot_log_sigma = nn.Parameter(torch.zeros(1, 1, cfg.slot_dim))
        nn.init.xavier_uniform_(self.slot_mu)
        nn.init.xavier_uniform_(self.slot_log_sigma)
        self.slot_attn = SlotAttention(d, cfg.slot_dim, cfg.slot_iters, cfg.mlp_hidden)
        self.slot_proj = nn.Linear(cfg.slot_dim, d, bias=False)
        self.blocks = nn.ModuleList(_DecoderBlock(d, cfg.tf_heads, cfg.dropout) for _ in range(cfg.tf_layers))
        self.ln_out = nn.LayerNorm(d)
        self.head = nn.Linear(d, cfg.vocab_size, bias=False)
        self.register_buffer(
            "train_step", torch.zeros(1, dtype=torch.long)
        )  # drives the τ anneal; checkpointed

    # -------------------------------------------------------------------------------------------- dVAE
    def tau(self) -> float:
        """Cosine-annealed Gumbel-softmax temperature at the current training step."""
        c, step = self.cfg, int(self.train_step.item())
        if step >= c.tau_steps:
            return c.tau_final
        return c.tau_final + 0.5 * (c.tau_start - c.tau_final) * (
            1.0 + math.cos(math.pi * step / c.tau_steps)
        )

    def _input(self, batch: dict[str, Any]) -> tuple[torch.Tensor, int | None]:
        x, views = fold_views(check_input(batch, "rgbd"), 2)
        if tuple(x.shape[-2:]) != self.image_size:
            raise ValueError(
                f"batch['x'] image size {tuple(x.shape[-2:])} differs from the model's {self.image_size}"
            )
        return x, views

    def tokenize(self, x: torch.Tensor) -> torch.Tensor:
        """``x [B, 4, H, W]`` → dVAE tokens ``[B, h, w]`` (int64 in [0, vocab_size))."""
        return self.dvae.encode(x).argmax(1)

    def decode_tokens(self, tokens: torch.Tensor) -> torch.Tensor:
        """``tokens [B, h, w]`` → RGB-D ``[B, 4, H, W]`` through the dVAE decoder (one-hot codes)."""
        onehot = F.one_hot(tokens, self.cfg.vocab_size).permute(0, 3, 1, 2).to(self.pos.dtype)
        return self.dvae.decode(onehot)

    # -------------------------------------------------------------------------------------------- slots
    def initial_slots(self, batch_size: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``[B, K, slot_dim]`` = mu + σ · ε (SLATE's Gaussian initialisation)."""
        eps = torch.randn(
            batch_size, self.cfg.num_slots, self.cfg.slot_dim, device=self.slot_mu.device, generator=generator
        )
        return self.slot_mu + self.slot_log_sigma.exp() * eps

    def _eval_slots(self, batch_size: int) -> torch.Tensor:
        g = torch.Generator(device=self.slot_mu.device)
        g.manual_seed(self.cfg.eval_slot_seed)
        return self.initial_slots(batch_size, g)

    def _embed(self, tokens: torch.Tensor) -> torch.Tensor:
        """``tokens [B, L]`` → ``[BOS, z_1 … z_L]`` embeddings + positions ``[B, L + 1, d_model]``."""
        bos = torch.full((tokens.shape[0], 1), self.cfg.vocab_size, dtype=torch.long, device=tokens.device)
        return self.emb_drop(
            self.dictionary(torch.cat([bos, tokens], 1)) + self.pos[:, : tokens.shape[1] + 1]
        )

    def _decode_tf(self, seq: torch.Tensor, slots_d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Transformer over ``seq [B, n, d]`` attending to ``slots_d [B, K, d]``
        → (logits [B, n, V], w [B, n, K])."""
        n = seq.shape[1]
        causal = torch.ones(n, n, dtype=torch.bool, device=seq.device).triu(1)
        w = None
        for blk in self.blocks:
            seq, w = blk(seq, slots_d, causal)
        return self.head(self.ln_out(seq)), w

    # -------------------------------------------------------------------------------------------- protocol
    def forward(
        self, batch: dict[str, Any], init_slots: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        x, _ = self._input(batch)
        b = x.shape[0]
        logp = self.dvae.encode(x)  # [B, V, h, w]
        if self.training:
            z = F.gumbel_softmax(logp, tau=self.tau(), hard=False, dim=1)
            self.train_step += 1
        else:
            z = F.one_hot(logp.argmax(1), self.cfg.vocab_size).permute(0, 3, 1, 2).to(logp.dtype)
        dvae_recon = self.dvae.decode(z)
        tokens = logp.argmax(1).flatten(1)  # [B, L]: targets, no gradient
        emb = self._embed(tokens)
        slots0 = self.initial_slots(b) if init_slots is None else init_slots
        slots, attn = self.slot_attn(emb[:, 1:], slots0)
        logits, w = self._decode_tf(emb[:, :-1], self.slot_proj(slots))
        return {
            "dvae_recon": dvae_recon,
            "token_logits": logits,
            "tokens": tokens,
            "slots": slots,
            "slot_attn": attn,
            "cross_attn": w,
        }

    def loss(self, batch: dict[str, Any], out: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        x, _ = self._input(batch)
        terms = rgbd_loss(
            out["dvae_recon"], x, depth_weight=self.cfg.depth_weight, valid=valid_mask(batch, x)
        )
        logits = out["token_logits"].float()
        ce = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), out["tokens"].reshape(-1), reduction="sum")
        terms["ce"] = ce / x.shape[0]  # per image, summed over tokens (SLATE)
        terms["loss"] = terms["rec"] + terms["ce"]
        return terms

    @torch.no_grad()
    def generate_tokens(self, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Greedy autoregressive decoding from ``slots [B, K, slot_dim]``
        → (tokens [B, h, w], masks [B, K, h, w]).

        Uses a key/value cache per layer, so each new token costs one position's worth of compute; the
        cross-attention weights of every position (last layer) form the masks.
        """
        b = slots.shape[0]
        n = self.token_grid[0] * self.token_grid[1]
        slots_d = self.slot_proj(slots)
        caches: list[list[torch.Tensor]] = [[] for _ in self.blocks]
        tok = torch.full((b,), self.cfg.vocab_size, dtype=torch.long, device=slots.device)  # BOS
        tokens, weights = [], []
        for i in range(n):  # autoregression is sequential by definition
            x = self.dictionary(tok)[:, None] + self.pos[:, i : i + 1]
            w = None
            for blk, cache in zip(self.blocks, caches):
                x, w = blk.step(x, slots_d, cache)
            tok = self.head(self.ln_out(x))[:, 0].argmax(-1)
            tokens.append(tok)
            weights.append(w[:, 0])
        masks = torch.stack(weights, 2).float().reshape(b, -1, *self.token_grid)  # [B, K, h, w]
        return torch.stack(tokens, 1).reshape(b, *self.token_grid), masks

    @torch.no_grad()
    def reconstruct(self, batch: dict[str, Any], init_slots: torch.Tensor | None = None) -> ReconOutput:
        x, views = self._input(batch)
        emb = self._embed(self.tokenize(x).flatten(1))
        slots0 = self._eval_slots(x.shape[0]) if init_slots is None else init_slots
        slots, _ = self.slot_attn(emb[:, 1:], slots0)
        tokens, masks = self.generate_tokens(slots)
        recon = self.decode_tokens(tokens).float()
        masks = F.interpolate(masks, size=self.image_size, mode="bilinear", align_corners=False)
        keypoints = mask_centroids(masks) if views is None else None
        return ReconOutput(
            recon=unfold_views(recon, views), entity_masks=unfold_views(masks, views), keypoints=keypoints
        )


def build_slate(cfg: SLATEConfig, dataset_info: Any) -> SLATEModel:
    if modality_of(dataset_info) != "rgbd":
        raise ValueError(f"SLATE is an RGB-D baseline (4-channel images); got dataset {dataset_info!r}")
    shape = getattr(dataset_info, "spatial_shape", None)
    if shape is None and isinstance(dataset_info, Mapping):
        shape = dataset_info.get("spatial_shape")
    if shape is None:
        raise ValueError("SLATE needs the image size: dataset_info.spatial_shape (H, W) is missing")
    return SLATEModel(cfg, tuple(shape)[-2:])
