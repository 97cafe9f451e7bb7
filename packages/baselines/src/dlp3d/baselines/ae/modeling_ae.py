"""Deterministic convolutional autoencoder (AE) for RGB voxels, occupancy voxels and RGB-D images.

Shapes (``S`` = spatial axes: ``D, H, W`` for voxels, ``H, W`` for images; ``s = S / 2**len(ch_mult)``):

    x [B, C, *S] --encoder--> z [B, latent_channels, *s] --decoder--> output [B, C, *S]

Output heads: RGB voxels and RGB-D use a sigmoid (values in [0, 1]); occupancy voxels keep the logits for
the weighted BCE and report ``sigmoid(logits)`` as the occupancy probability.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from dlp3d.baselines.ae.configuration_ae import AEConfig
from dlp3d.baselines.common.conv import ConvDecoder, ConvEncoder
from dlp3d.baselines.common.losses import reconstruction_loss
from dlp3d.baselines.common.modality import check_input
from dlp3d.baselines.common.views import fold_views, unfold_views
from dlp3d.core.data.modality import in_channels, modality_of, spatial_dims
from dlp3d.core.models.base import ReconOutput

__all__ = ["AEModel", "build_ae"]


class AEModel(nn.Module):
    """AE baseline. ``modality``: ``rgb_voxels`` | ``occ_voxels`` | ``rgbd`` (see ``common.modality``)."""

    config_class = AEConfig
    latent_factor = 1  # the encoder emits latent_channels × this (2 for the VAE's mean and log-variance)

    def __init__(self, cfg: AEConfig, modality: str):
        super().__init__()
        self.cfg, self.modality = cfg, modality_of(modality)
        self.dims = spatial_dims(self.modality)
        c = in_channels(self.modality)
        self.encoder = ConvEncoder(
            self.dims,
            c,
            cfg.latent_channels * self.latent_factor,
            cfg.base_channels,
            tuple(cfg.ch_mult),
            cfg.blocks,
        )
        self.decoder = ConvDecoder(
            self.dims, cfg.latent_channels, c, cfg.base_channels, tuple(cfg.ch_mult), cfg.blocks
        )
        if self.modality in ("occ_voxels", "rgb_voxels"):
            # most voxels are empty (occupancy 0, RGB 0): start from a sparse, dark prediction, as 3D-DLP-V
            # starts its occupancy logits at logit(0.05)
            nn.init.constant_(self.decoder.net[-1].bias, float(torch.logit(torch.tensor(0.05))))

    # -------------------------------------------------------------------------------------------- pieces
    def _input(self, batch: dict[str, Any], *, training: bool = True) -> tuple[torch.Tensor, int | None]:
        # the RGB-voxel loss needs the ground-truth occupancy; reconstruction does not
        x = check_input(batch, self.modality, need_occ=training and self.modality == "rgb_voxels")
        x, views = fold_views(x, self.dims)
        f = self.encoder.downsampling
        if any(s % f for s in x.shape[2:]):
            raise ValueError(
                f"batch['x'] spatial shape {tuple(x.shape[2:])} must be divisible by 2**len(ch_mult) = {f}"
            )
        return x, views

    def bottleneck(self, h: torch.Tensor) -> dict[str, torch.Tensor]:
        """Encoder features → latent ``z`` (identity for the AE)."""
        return {"z": h}

    def decode(self, z: torch.Tensor) -> dict[str, torch.Tensor]:
        """``z [B, latent_channels, *s]`` → ``recon [B, C, *S]`` (+ ``logits`` for occupancy)."""
        raw = self.decoder(z)
        if self.modality == "occ_voxels":
            return {"logits": raw, "recon": torch.sigmoid(raw)}
        return {"recon": torch.sigmoid(raw)}

    # -------------------------------------------------------------------------------------------- protocol
    def forward(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        x, _ = self._input(batch)
        out = self.bottleneck(self.encoder(x))
        out.update(self.decode(out["z"]))
        return out

    def loss(self, batch: dict[str, Any], out: dict[str, Any]) -> dict[str, torch.Tensor]:
        terms = reconstruction_loss(self.modality, batch, out, self.cfg)
        terms["loss"] = terms["rec"]
        return terms

    @torch.no_grad()
    def reconstruct(self, batch: dict[str, Any]) -> ReconOutput:
        x, views = self._input(batch, training=False)
        z = self.bottleneck(self.encoder(x))
        z = z.get("mu", z["z"])  # the VAE reconstructs from its posterior mean
        recon = self.decode(z)["recon"].float()
        return ReconOutput(recon=unfold_views(recon, views))


def build_ae(cfg: AEConfig, dataset_info: Any) -> AEModel:
    return AEModel(cfg, modality_of(dataset_info))
