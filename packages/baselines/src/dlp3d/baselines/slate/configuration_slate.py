"""Configuration of the SLATE baseline (Singh et al., 2022) adapted to 4-channel RGB-D input."""

from __future__ import annotations

from dataclasses import dataclass

from dlp3d.core.config import Config, ConfigError, doc

__all__ = ["SLATEConfig"]


@dataclass
class SLATEConfig(Config):
    """SLATE: a discrete VAE (Gumbel-softmax, ``vocab_size`` tokens on a grid ``dvae_downsampling``×
    coarser than
    the image) whose token embeddings feed slot attention, and an autoregressive transformer decoder that
    predicts the dVAE tokens conditioned on the slots (cross-attention). Reconstruction = dVAE decoding of the
    transformer's greedy tokens; per-slot masks = the decoder's cross-attention over slots.
    """

    vocab_size: int = doc(512, "dVAE codebook size (number of discrete tokens)")
    dvae_channels: int = doc(64, "dVAE encoder/decoder width")
    dvae_downsampling: int = doc(4, "image pixels per token along each axis (SLATE: 4); a power of two")
    d_model: int = doc(192, "token embedding / transformer width")
    num_slots: int = doc(8, "K: number of slots")
    slot_dim: int = doc(192, "slot size")
    slot_iters: int = doc(3, "slot-attention iterations (SLATE: 3)")
    mlp_hidden: int = doc(384, "hidden width of the slot-attention MLP")
    tf_layers: int = doc(4, "transformer decoder layers")
    tf_heads: int = doc(4, "transformer decoder attention heads")
    dropout: float = doc(0.1, "dropout in the transformer decoder and on token embeddings (SLATE: 0.1)")
    tau_start: float = doc(1.0, "Gumbel-softmax temperature at step 0 (SLATE: 1.0)")
    tau_final: float = doc(0.1, "Gumbel-softmax temperature after tau_steps (SLATE: 0.1)")
    tau_steps: int = doc(30000, "training steps of the cosine temperature anneal (SLATE: 30000)")
    eval_slot_seed: int = doc(
        0, "seed of the initial-slot noise used by reconstruct() (deterministic evaluation)"
    )
    depth_weight: float = doc(1.0, "weight of the depth MSE relative to the RGB MSE (as 3D-DLP-D)")

    def validate(self) -> None:
        for name in (
            "vocab_size",
            "dvae_channels",
            "d_model",
            "num_slots",
            "slot_dim",
            "slot_iters",
            "mlp_hidden",
            "tf_layers",
            "tf_heads",
            "tau_steps",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"SLATEConfig.{name}: must be >= 1, got {getattr(self, name)}")
        f = self.dvae_downsampling
        if f < 2 or f & (f - 1):
            raise ConfigError(f"SLATEConfig.dvae_downsampling: must be a power of two >= 2, got {f}")
        if self.d_model % self.tf_heads:
            raise ConfigError(f"SLATEConfig.tf_heads: must divide d_model={self.d_model}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"SLATEConfig.dropout: must be in [0, 1), got {self.dropout}")
        if not (self.tau_start > 0 and self.tau_final > 0):
            raise ConfigError("SLATEConfig.tau_start/tau_final: must be > 0")
        if self.depth_weight < 0:
            raise ConfigError(f"SLATEConfig.depth_weight: must be >= 0, got {self.depth_weight}")
