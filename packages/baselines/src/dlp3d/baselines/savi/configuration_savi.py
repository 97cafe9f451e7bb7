"""Configuration of the SAVi baseline (Kipf et al., 2022) adapted to 4-channel RGB-D input."""

from __future__ import annotations

from dataclasses import dataclass

from dlp3d.core.config import Config, ConfigError, doc

__all__ = ["SAViConfig"]


@dataclass
class SAViConfig(Config):
    """SAVi: CNN encoder + soft position embedding → slot attention (corrector) with learned initial slots →
    transformer predictor that propagates slots to the next frame → spatial broadcast decoder producing
    per-slot
    RGB-D and alpha logits (alpha = softmax over slots). Single frames ``[B, 4, H, W]`` are one step of the
    corrector (the paper's use); multi-view batches ``[B, V, 4, H, W]`` are treated as a sequence of V frames,
    the predictor carrying the slots from one view to the next.
    """

    num_slots: int = doc(8, "K: number of slots (the paper's figures show 8)")
    slot_dim: int = doc(128, "slot size (SAVi: 128)")
    slot_iters: int = doc(
        2, "slot-attention iterations per frame (SAVi uses 1 on video; single frames get 2)"
    )
    mlp_hidden: int = doc(256, "hidden width of the slot-attention MLP and the encoder's output MLP")
    enc_channels: int = doc(64, "encoder CNN width (4 conv layers, 5×5)")
    enc_strides: tuple[int, ...] = doc(
        (1, 1, 1, 1), "stride of each encoder conv; their product downsamples the input"
    )
    dec_channels: int = doc(64, "spatial broadcast decoder width")
    dec_upsamplings: int = doc(
        3, "stride-2 transposed convs in the decoder; slots are broadcast to H/2^n × W/2^n"
    )
    predictor_heads: int = doc(4, "attention heads of the transformer predictor")
    depth_weight: float = doc(1.0, "weight of the depth MSE relative to the RGB MSE (as 3D-DLP-D)")

    def validate(self) -> None:
        for name in (
            "num_slots",
            "slot_dim",
            "slot_iters",
            "mlp_hidden",
            "enc_channels",
            "dec_channels",
            "predictor_heads",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"SAViConfig.{name}: must be >= 1, got {getattr(self, name)}")
        if self.dec_upsamplings < 0:
            raise ConfigError(f"SAViConfig.dec_upsamplings: must be >= 0, got {self.dec_upsamplings}")
        if not self.enc_strides or any(s not in (1, 2) for s in self.enc_strides):
            raise ConfigError(f"SAViConfig.enc_strides: each stride must be 1 or 2, got {self.enc_strides}")
        if self.slot_dim % self.predictor_heads:
            raise ConfigError(f"SAViConfig.predictor_heads: must divide slot_dim={self.slot_dim}")
        if self.depth_weight < 0:
            raise ConfigError(f"SAViConfig.depth_weight: must be >= 0, got {self.depth_weight}")
