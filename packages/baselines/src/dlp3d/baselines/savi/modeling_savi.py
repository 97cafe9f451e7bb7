"""SAVi (Slot Attention for Video, Kipf et al., 2022) on 4-channel RGB-D frames.

Per frame ``t`` (a single image is one frame):

    x_t [B, 4, H, W] --CNN + soft position embedding + MLP--> features [B, N, slot_dim]   (N = H·W / stride²)
    slots_t = SlotAttention(features, slots_pred_t)                      corrector, [B, K, slot_dim]
    slots_pred_{t+1} = Predictor(slots_t)                                transformer over slots
    slots_pred_0 = learned initial slots (SAVi's learned initialisation, ``slot_init [K, slot_dim]``)

Spatial broadcast decoder, per slot: broadcast to ``[H/2^n, W/2^n]`` + position embedding → transposed convs →
``[K, 5, H, W]``: RGB-D (sigmoid) and an alpha logit; ``alpha = softmax over slots`` and
``recon = Σ_k alpha_k · rgbd_k``. The alpha masks are the per-slot entity masks.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from dlp3d.baselines.common.losses import rgbd_loss, valid_mask
from dlp3d.baselines.common.modality import check_input
from dlp3d.baselines.common.slots import SlotAttention, SoftPositionEmbed, coord_grid
from dlp3d.baselines.savi.configuration_savi import SAViConfig
from dlp3d.core.data.modality import modality_of
from dlp3d.core.models.base import ReconOutput

__all__ = ["SAViModel", "build_savi", "mask_centroids"]


def mask_centroids(masks: torch.Tensor) -> torch.Tensor:
    """``masks [B, K, H, W]`` → mass centroids ``[B, K, 2]`` as (x, y) in normalised [-1, 1] coordinates."""
    grid = coord_grid(masks.shape[-2:], masks.device, masks.dtype)[..., :2] * 2.0 - 1.0  # [H, W, 2]
    mass = masks.sum((-2, -1)).clamp_min(1e-8)
    return torch.einsum("bkhw,hwc->bkc", masks, grid) / mass[..., None]


class SAViModel(nn.Module):
    config_class = SAViConfig

    def __init__(self, cfg: SAViConfig):
        super().__init__()
        self.cfg = cfg
        c, d = cfg.enc_channels, cfg.slot_dim
        layers: list[nn.Module] = []
        c_in = 4
        for i, s in enumerate(cfg.enc_strides):
            layers.append(nn.Conv2d(c_in, c, 5, stride=s, padding=2))
            if i < len(cfg.enc_strides) - 1:
                layers.append(nn.ReLU())
            c_in = c
        self.enc_cnn = nn.Sequential(*layers)
        self.enc_pos = SoftPositionEmbed(c)
        self.enc_mlp = nn.Sequential(
            nn.LayerNorm(c), nn.Linear(c, cfg.mlp_hidden), nn.ReLU(), nn.Linear(cfg.mlp_hidden, d)
        )
        self.slot_init = nn.Parameter(torch.randn(cfg.num_slots, d) * d**-0.5)  # learned initial slots
        self.corrector = SlotAttention(d, d, cfg.slot_iters, cfg.mlp_hidden)
        self.predictor = nn.TransformerEncoderLayer(
            d,
            cfg.predictor_heads,
            dim_feedforward=cfg.mlp_hidden,
            dropout=0.0,
            batch_first=True,
            norm_first=True,
        )
        self.dec_pos = SoftPositionEmbed(d)
        dec: list[nn.Module] = []
        c_in = d
        for _ in range(cfg.dec_upsamplings):
            dec += [
                nn.ConvTranspose2d(c_in, cfg.dec_channels, 5, stride=2, padding=2, output_padding=1),
                nn.ReLU(),
            ]
            c_in = cfg.dec_channels
        dec += [
            nn.Conv2d(c_in, cfg.dec_channels, 5, padding=2),
            nn.ReLU(),
            nn.Conv2d(cfg.dec_channels, 5, 3, padding=1),
        ]
        self.decoder = nn.Sequential(*dec)

    # -------------------------------------------------------------------------------------------- pieces
    def _frames(self, batch: dict[str, Any]) -> torch.Tensor:
        """``batch['x']`` as frames ``[B, T, 4, H, W]`` (T = 1 for single images, V for multi-view)."""
        x = check_input(batch, "rgbd")
        if x.ndim == 4:
            x = x[:, None]
        f = 2**self.cfg.dec_upsamplings
        if x.shape[-2] % f or x.shape[-1] % f:
            raise ValueError(
                f"batch['x'] image size {tuple(x.shape[-2:])} must be divisible by 2**dec_upsamplings = {f}"
            )
        return x

    def initial_slots(self, batch_size: int) -> torch.Tensor:
        """``[B, K, slot_dim]``: the learned initialisation, shared by every sample."""
        return self.slot_init[None].expand(batch_size, -1, -1)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """``x [B, 4, H, W]`` → features ``[B, N, slot_dim]``."""
        h = self.enc_cnn(x).permute(0, 2, 3, 1)  # [B, h, w, C]
        h = self.enc_pos(h)
        return self.enc_mlp(h.flatten(1, 2))

    def decode(self, slots: torch.Tensor, size: tuple[int, int]) -> dict[str, torch.Tensor]:
        """``slots [B, K, d]`` → ``recon [B, 4, H, W]``, ``slot_rgbd [B, K, 4, H, W]``,
        ``masks [B, K, 1, H, W]``."""
        b, k, d = slots.shape
        f = 2**self.cfg.dec_upsamplings
        h0, w0 = size[0] // f, size[1] // f
        grid = slots.reshape(b * k, 1, 1, d).expand(-1, h0, w0, -1)
        grid = self.dec_pos(grid).permute(0, 3, 1, 2)
        out = self.decoder(grid).reshape(b, k, 5, *size)
        rgbd = torch.sigmoid(out[:, :, :4])
        masks = out[:, :, 4:].float().softmax(dim=1).to(rgbd.dtype)
        return {"recon": (masks * rgbd).sum(1), "slot_rgbd": rgbd, "masks": masks}

    def process(
        self, frames: torch.Tensor, init_slots: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Runs corrector/predictor over ``frames [B, T, 4, H, W]``; returns per-frame slots ``[B, T, K, d]``,
        attention ``[B, T, K, N]`` and decodings (``recon [B, T, 4, H, W]``,
        ``masks [B, T, K, 1, H, W]`` …)."""
        b, t = frames.shape[:2]
        slots = self.initial_slots(b) if init_slots is None else init_slots
        all_slots, all_attn = [], []
        for i in range(t):  # recurrent over frames (inherently sequential)
            if i > 0:
                slots = self.predictor(slots)
            slots, attn = self.corrector(self.encode(frames[:, i]), slots)
            all_slots.append(slots)
            all_attn.append(attn)
        slots_t = torch.stack(all_slots, 1)
        dec = self.decode(slots_t.flatten(0, 1), tuple(frames.shape[-2:]))
        out = {k: v.reshape(b, t, *v.shape[1:]) for k, v in dec.items()}
        out["slots"] = slots_t
        out["attn"] = torch.stack(all_attn, 1)
        return out

    # -------------------------------------------------------------------------------------------- protocol
    def forward(
        self, batch: dict[str, Any], init_slots: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        return self.process(self._frames(batch), init_slots)

    def loss(self, batch: dict[str, Any], out: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        x = self._frames(batch).flatten(0, 1)
        terms = rgbd_loss(
            out["recon"].flatten(0, 1), x, depth_weight=self.cfg.depth_weight, valid=valid_mask(batch, x)
        )
        terms["loss"] = terms["rec"]
        return terms

    @torch.no_grad()
    def reconstruct(self, batch: dict[str, Any], init_slots: torch.Tensor | None = None) -> ReconOutput:
        single = batch["x"].ndim == 4 if isinstance(batch.get("x"), torch.Tensor) else True
        out = self.process(self._frames(batch), init_slots)
        recon, masks = (
            out["recon"].float(),
            out["masks"][:, :, :, 0].float(),
        )  # [B, T, 4, H, W], [B, T, K, H, W]
        if single:
            return ReconOutput(
                recon=recon[:, 0], entity_masks=masks[:, 0], keypoints=mask_centroids(masks[:, 0])
            )
        return ReconOutput(recon=recon, entity_masks=masks)


def build_savi(cfg: SAViConfig, dataset_info: Any) -> SAViModel:
    if modality_of(dataset_info) != "rgbd":
        raise ValueError(f"SAVi is an RGB-D baseline (4-channel images); got dataset {dataset_info!r}")
    return SAViModel(cfg)
