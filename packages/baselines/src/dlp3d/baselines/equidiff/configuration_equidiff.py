"""Configuration of EquiDiff (voxel only): a C4-equivariant diffusion policy on the RGB voxel grid.

Symmetry: rotations by multiples of 90° about the workspace's vertical axis (through the voxel grid's centre).
Vectors that rotate are given as (x, y) index pairs: for MimicGen's 7-d OSC delta action
``[dx, dy, dz, drx, dry, drz, gripper]`` the pairs are (0, 1) and (3, 4) (translation and axis-angle); for the
10-d proprio ``[eef (3), rot6d col1 (3), rot6d col2 (3), gripper]`` they are (0, 1), (3, 4), (6, 7), with the
eef position taken relative to ``rotation_center_xy``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from dlp3d.core.config import Config, ConfigError, doc
from dlp3d.core.policies.train_config import CPU_RECIPE, BasePolicyTrainConfig

__all__ = ["EquiDiffConfig", "EquiDiffTrainConfig", "get_equidiff_preset", "PRESETS"]

PRESETS = ("smoke", "cpu", "paper")


@dataclass
class EquiDiffConfig(Config):
    """Encoder (C4 group-conv stack), frame-wise temporal denoiser and DDPM (epsilon prediction)."""

    #: fields set from the training data, not by a preset (the protocol's drift checks do not compare them):
    #: the action / proprio widths and the grid centre the C4 rotations turn about
    data_fields: ClassVar[frozenset[str]] = frozenset({"action_dim", "proprio_dim", "rotation_center_xy"})

    in_channels: int = doc(3, "voxel channels (3 = RGB; 4 = RGB + occupancy)")
    enc_fields: list[int] = doc(
        lambda: [16, 32, 64, 128],
        "regular fields per encoder stage (x4 channels); 2x max-pooling between stages",
        factory=True,
    )
    kernel: int = doc(3, "odd 3-D kernel size of the group convolutions")
    action_dim: int = doc(7, "A: action width")
    proprio_dim: int = doc(10, "P: proprio width")
    action_pairs: list[list[int]] = doc(
        lambda: [[0, 1], [3, 4]], "(x, y) index pairs of rotating action vectors", factory=True
    )
    proprio_pairs: list[list[int]] = doc(
        lambda: [[0, 1], [3, 4], [6, 7]], "(x, y) index pairs of rotating proprio vectors", factory=True
    )
    rotation_center_xy: list[float] = doc(
        lambda: [0.0, 0.0],
        "world (x, y) of the grid centre (the rotation axis), subtracted from proprio[0:2]",
        factory=True,
    )
    horizon: int = doc(16, "H: predicted action steps")
    n_exe_steps: int = doc(8, "actions executed per plan before replanning")
    hidden: int = doc(256, "channels of the temporal (1-D conv) denoiser")
    cond_dim: int = doc(256, "width of the FiLM conditioning vector (observation features + time)")
    n_blocks: int = doc(4, "conditional residual 1-D conv blocks")
    kernel_t: int = doc(5, "temporal kernel size")
    diffusion_steps: int = doc(100, "DDPM steps (cosine schedule, epsilon prediction)")

    def validate(self) -> None:
        if self.kernel % 2 != 1 or self.kernel_t % 2 != 1:
            raise ConfigError("EquiDiffConfig.kernel/kernel_t: must be odd")
        if not self.enc_fields or min(self.enc_fields) <= 0:
            raise ConfigError(f"EquiDiffConfig.enc_fields: need positive field counts, got {self.enc_fields}")
        if self.n_exe_steps > self.horizon:
            raise ConfigError(
                f"EquiDiffConfig.n_exe_steps: {self.n_exe_steps} exceeds horizon {self.horizon}"
            )
        for name, width in (("action_pairs", self.action_dim), ("proprio_pairs", self.proprio_dim)):
            for p in getattr(self, name):
                if len(p) != 2 or not all(0 <= i < width for i in p):
                    raise ConfigError(f"EquiDiffConfig.{name}: bad pair {p} for width {width}")
        if len(self.rotation_center_xy) != 2:
            raise ConfigError("EquiDiffConfig.rotation_center_xy: expected [x, y]")

    @classmethod
    def preset(
        cls, name: str, horizon: int = 16, n_exe_steps: int = 8
    ) -> tuple[EquiDiffConfig, EquiDiffTrainConfig]:
        """``smoke`` (seconds), ``cpu`` (6000 steps: about 45 min on one thread at 32³ with native bf16),
        ``paper`` (64³ GPU scale)."""
        if name == "smoke":
            return (
                cls(
                    enc_fields=[2, 4],
                    hidden=32,
                    cond_dim=32,
                    n_blocks=1,
                    diffusion_steps=10,
                    horizon=min(horizon, 8),
                    n_exe_steps=min(n_exe_steps, 4),
                ),
                EquiDiffTrainConfig(batch_size=4, lr=1e-3, steps=20, ema_start=5, log_every=5, ckpt_every=10),
            )
        if name == "cpu":
            return (
                cls(
                    enc_fields=[4, 8, 16, 32],
                    hidden=128,
                    cond_dim=128,
                    n_blocks=3,
                    diffusion_steps=20,
                    horizon=horizon,
                    n_exe_steps=n_exe_steps,
                ),
                # the shared cpu recipe, at the step count that costs EquiDiff about what 10 000 steps
                # cost EC-Diffuser
                EquiDiffTrainConfig(
                    batch_size=16,
                    lr=3e-4,
                    steps=6000,
                    **CPU_RECIPE,
                    ema_start=300,
                    log_every=50,
                    ckpt_every=500,
                    bf16=True,
                ),
            )
        if name == "paper":
            return cls(horizon=horizon, n_exe_steps=n_exe_steps), EquiDiffTrainConfig()
        raise ConfigError(f"unknown EquiDiff preset {name!r}; choose one of {list(PRESETS)}")

    @property
    def downsample(self) -> int:
        """The grid side must be divisible by this (exact equivariance of the 2x pooling)."""
        return 2 ** (len(self.enc_fields) - 1)


@dataclass
class EquiDiffTrainConfig(BasePolicyTrainConfig):
    """Optimisation of EquiDiff (encoder and denoiser): the fields every policy family shares
    (:class:`~dlp3d.core.policies.BasePolicyTrainConfig`: schedule, held-out demos, checkpoint choice) at
    EquiDiff's defaults."""

    batch_size: int = doc(64, "samples per step")
    weight_decay: float = doc(1e-6, "AdamW weight decay")
    steps: int = doc(100_000, "optimisation steps")
    bf16: bool = doc(False, "bf16 autocast (CPU AMX / CUDA): large gains for the 3-D convolutions")


def get_equidiff_preset(
    preset: str, horizon: int = 16, n_exe_steps: int = 8
) -> tuple[EquiDiffConfig, EquiDiffTrainConfig]:
    """:meth:`EquiDiffConfig.preset`."""
    return EquiDiffConfig.preset(preset, horizon, n_exe_steps)
