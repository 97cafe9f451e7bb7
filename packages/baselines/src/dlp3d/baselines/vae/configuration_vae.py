"""Configuration of the variational autoencoder baseline (VAE)."""

from __future__ import annotations

from dataclasses import dataclass

from dlp3d.baselines.ae.configuration_ae import AEConfig
from dlp3d.core.config import ConfigError, doc

__all__ = ["VAEConfig"]


@dataclass
class VAEConfig(AEConfig):
    """VAE: the AE architecture with a diagonal-Gaussian latent grid;
    loss ``rec + beta · KL(q(z|x) || N(0, I))``.

    ``beta`` was chosen by the sweep recorded in docs/BASELINES.md (the paper: "we tune β_KL").
    """

    beta: float = doc(
        1.0,
        "weight of the KL term (per-sample sum over latent dims, batch mean); presets set the swept value",
    )

    def validate(self) -> None:
        super().validate()
        if self.beta < 0:
            raise ConfigError(f"VAEConfig.beta: must be >= 0, got {self.beta}")
