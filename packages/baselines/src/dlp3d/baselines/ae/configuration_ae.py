"""Configuration of the deterministic convolutional autoencoder baseline (AE)."""

from __future__ import annotations

from dataclasses import dataclass

from dlp3d.core.config import Config, ConfigError, doc

__all__ = ["AEConfig"]


@dataclass
class AEConfig(Config):
    """AE: conv encoder → spatial latent grid → mirrored conv decoder (3D convs for voxels, 2D for RGB-D).

    The input modality (RGB voxels, occupancy voxels, RGB-D) comes from the dataset at ``build()`` time; the
    reconstruction loss is the one of the 3D-DLP model of that modality
    (see ``dlp3d.baselines.common.losses``).
    The latent is a grid of ``latent_channels`` at ``resolution / 2**len(ch_mult)`` per axis.
    """

    base_channels: int = doc(32, "width of the first conv stage (3D-DLP's base CNN channel count is 32)")
    ch_mult: tuple[int, ...] = doc(
        (1, 2, 4, 4), "channel multiplier per stage; each stage halves the resolution"
    )
    blocks: int = doc(1, "residual blocks per stage (encoder and decoder)")
    latent_channels: int = doc(8, "channels of the latent grid (the bottleneck)")
    lambda_chroma: float = doc(500.0, "RGB voxels: weight of the chroma term (paper: 500)")
    lambda_dice: float = doc(0.2, "occupancy voxels: weight of the soft Dice term (paper: 0.2)")
    dice_eps: float = doc(1e-6, "occupancy voxels: ε of the soft Dice term (paper: 1e-6)")

    def validate(self) -> None:
        name = type(self).__name__
        if self.base_channels < 1 or self.latent_channels < 1 or self.blocks < 0:
            raise ConfigError(f"{name}: base_channels, latent_channels must be >= 1 and blocks >= 0")
        if not self.ch_mult or min(self.ch_mult) < 1:
            raise ConfigError(f"{name}.ch_mult: needs at least one stage, all multipliers >= 1")
        if self.lambda_chroma < 0 or self.lambda_dice < 0 or not self.dice_eps > 0:
            raise ConfigError(f"{name}: lambda_chroma, lambda_dice must be >= 0 and dice_eps > 0")
