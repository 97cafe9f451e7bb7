"""Variational autoencoder (VAE) baseline: the AE with a Gaussian latent grid (Kingma & Welling, 2014).

    x [B, C, *S] --encoder--> (mu, logvar) [B, latent_channels, *s] --reparameterise--> z --decoder--> output

Training samples ``z = mu + exp(logvar / 2) · eps``; ``reconstruct()`` decodes ``mu`` (eval mode is
deterministic). KL per sample is summed over every latent element and averaged over the batch, the same
reduction as the reconstruction terms.
"""

from __future__ import annotations

from typing import Any

import torch

from dlp3d.baselines.ae.modeling_ae import AEModel
from dlp3d.baselines.vae.configuration_vae import VAEConfig
from dlp3d.core.data.modality import modality_of
from dlp3d.core.models.common.kl import kl_gaussian

__all__ = ["VAEModel", "build_vae"]


class VAEModel(AEModel):
    config_class = VAEConfig
    latent_factor = 2

    def bottleneck(self, h: torch.Tensor) -> dict[str, torch.Tensor]:
        mu, logvar = h.chunk(2, dim=1)
        logvar = logvar.clamp(-20.0, 10.0)
        if self.training:
            z = mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)
        else:
            z = mu
        return {"z": z, "mu": mu, "logvar": logvar}

    def loss(self, batch: dict[str, Any], out: dict[str, Any]) -> dict[str, torch.Tensor]:
        terms = super().loss(batch, out)
        kl = kl_gaussian(out["mu"].flatten(1), out["logvar"].flatten(1)).mean()
        terms["kl"] = kl
        terms["loss"] = terms["rec"] + self.cfg.beta * kl
        return terms


def build_vae(cfg: VAEConfig, dataset_info: Any) -> VAEModel:
    return VAEModel(cfg, modality_of(dataset_info))
