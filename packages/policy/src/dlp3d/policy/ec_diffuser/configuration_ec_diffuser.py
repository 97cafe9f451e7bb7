"""Configuration of the entity-centric diffusion policy (EC-Diffuser with proprio and language tokens).

Names used throughout the policy code:

- ``H`` planning horizon (slots of the denoised window), ``exe`` executed steps per plan (receding horizon);
- ``M`` particles per frame, ``F`` particle-token width (12 for 3D-DLP voxel tokens:
  ``[z_p (3), z_s (3), depth (1, unused for voxels), z_t (1), z_f (4)]``);
- ``A`` action width (7 for MimicGen OSC deltas), ``P`` proprio width (10: eef position, 6-D rotation,
  gripper opening), ``G`` background-latent width (``z_bg``; 0 = no background token);
- ``L`` language tokens (0 when the policy is not language conditioned).

Presets (:meth:`ECDiffuserConfig.preset`): ``smoke`` (seconds, tests), ``cpu`` (the policy part of one task x
one method in about 75 min on one CPU thread), ``paper`` (the paper's Table "Hyperparameters for training
EC-Diffuser on 3D-DLP-VC").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from dlp3d.core.config import Config, ConfigError, doc
from dlp3d.core.policies.train_config import CPU_RECIPE, BasePolicyTrainConfig
from dlp3d.core.policies.train_config import POLICY_LR_SCHEDULES as LR_SCHEDULES

__all__ = [
    "ECDiffuserConfig",
    "PolicyTrainConfig",
    "TASK_HORIZONS",
    "horizon_for_task",
    "get_policy_preset",
    "PRESETS",
    "LR_SCHEDULES",
    "ACTION_WEIGHT_SLOTS",
    "lr_at",
]

ACTION_WEIGHT_SLOTS = ("all", "first")

# (planning horizon H, executed steps exe) per MimicGen task, from the authors' per-task configs.
TASK_HORIZONS: dict[str, tuple[int, int]] = {
    "stack": (16, 8),
    "coffee": (16, 8),
    "hammer_cleanup": (16, 8),
    "mug_cleanup": (16, 8),
    "pick_place": (16, 8),
    "three_piece_assembly": (16, 8),
    "nut_assembly": (24, 6),
    "square": (24, 6),
    "stack_three": (24, 6),
    "threading": (24, 6),
    "coffee_preparation": (32, 8),
    "kitchen": (32, 8),
}


def horizon_for_task(task: str) -> tuple[int, int]:
    """``(H, exe)`` for a MimicGen task; the paper's main configuration 16/8 for any other task (RLBench)."""
    return TASK_HORIZONS.get(task, (16, 8))


@dataclass
class ECDiffuserConfig(Config):
    """The denoiser (PINT: permutation-invariant transformer) and the diffusion process.

    Token widths (``particle_dim``, ``action_dim``, ``proprio_dim``, ``bg_dim``, ``language_dim``) are set
    from the token dataset (``cfg.replace(...)``); stored in the config so a checkpoint rebuilds itself.
    """

    #: fields set from the training data, not by a preset (the protocol's drift checks do not compare them)
    data_fields: ClassVar[frozenset[str]] = frozenset(
        {"particle_dim", "action_dim", "proprio_dim", "bg_dim", "language_dim"}
    )

    particle_dim: int = doc(12, "F: width of one particle token (12 for 3D-DLP voxel tokens)")
    action_dim: int = doc(7, "A: action width (7 = MimicGen OSC delta [dx, dy, dz, drot(3), gripper])")
    proprio_dim: int = doc(
        10, "P: proprio width (eef position 3, 6-D rotation 6, gripper opening 1); 0 = none"
    )
    bg_dim: int = doc(
        0,
        "G: background-latent (z_bg) width; 0 = no background token (set when z_bg is constant in the data)",
    )
    language_dim: int = doc(
        0, "width of the frozen text encoder's token states; 0 = not language conditioned"
    )
    max_language_tokens: int = doc(32, "language tokens are truncated/padded to this many (CLIP: 32)")
    horizon: int = doc(16, "H: planning horizon (denoised window length, slot 0 = current observation)")
    n_exe_steps: int = doc(8, "exe: actions executed from each plan before replanning")
    hidden_dim: int = doc(256, "transformer width")
    n_layers: int = doc(6, "AdaLN-Zero transformer blocks")
    n_heads: int = doc(8, "attention heads")
    mlp_ratio: float = doc(4.0, "MLP hidden width / transformer width inside each block")
    dropout: float = doc(0.0, "dropout in attention and MLP")
    diffusion_steps: int = doc(5, "T: DDPM steps (cosine schedule, x0 prediction, full ancestral sampling)")
    action_weight: float = doc(50.0, "L1 weight of the action dimensions (see action_weight_slots)")
    action_weight_slots: str = doc(
        "all",
        "which slots' actions get action_weight: 'all' (every slot) or 'first' (only a_0, the reference "
        "diffuser's loss weighting; the other slots' actions weigh 1)",
        compat="all",
    )

    def validate(self) -> None:
        for name in (
            "particle_dim",
            "action_dim",
            "horizon",
            "n_exe_steps",
            "hidden_dim",
            "n_layers",
            "n_heads",
            "diffusion_steps",
            "max_language_tokens",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"ECDiffuserConfig.{name}: must be positive, got {getattr(self, name)}")
        for name in ("proprio_dim", "bg_dim", "language_dim"):
            if getattr(self, name) < 0:
                raise ConfigError(f"ECDiffuserConfig.{name}: must be >= 0, got {getattr(self, name)}")
        if self.action_weight_slots not in ACTION_WEIGHT_SLOTS:
            raise ConfigError(
                f"ECDiffuserConfig.action_weight_slots: {self.action_weight_slots!r} not in "
                f"{list(ACTION_WEIGHT_SLOTS)}"
            )
        if self.n_exe_steps > self.horizon:
            raise ConfigError(
                f"ECDiffuserConfig.n_exe_steps: {self.n_exe_steps} exceeds the horizon {self.horizon}"
            )
        if self.hidden_dim % self.n_heads:
            raise ConfigError(
                f"ECDiffuserConfig.hidden_dim: {self.hidden_dim} is not divisible by n_heads={self.n_heads}"
            )

    @classmethod
    def preset(
        cls, name: str, horizon: int = 16, n_exe_steps: int = 8
    ) -> tuple[ECDiffuserConfig, PolicyTrainConfig]:
        """Model + training config of the named preset at planning horizon ``horizon`` / ``n_exe_steps``.

        - ``smoke``: 2 tiny layers, a few dozen steps: seconds, for tests and CI.
        - ``cpu``: 3 layers of width 128 (MLP ratio 2), batch 16, lr 1e-3 with a 500-step linear warm-up and
          cosine decay to 1e-5 over 10 000 steps, the ``cpu`` protocol's last 10 demos held out for
          :func:`action_fit`. The learner that converges on one thread: with ground-truth cube tokens 2000
          constant-lr steps on 20 demos stacked 1 / 15, this schedule on 190 + 10 DART demos stacks 25 / 30 on
          3D-DLP-VC tokens in about 75 min (docs/POLICY.md, docs/results/2026-12-21-3d-dlp-stack.md).
        - ``paper``: 6 layers / 8 heads / width 256, batch 512, lr 1e-4, T = 5, EMA 0.995.
        """
        h, exe = horizon, n_exe_steps
        if name == "smoke":
            return (
                cls(horizon=min(h, 8), n_exe_steps=min(exe, 4), hidden_dim=32, n_layers=2, n_heads=2),
                PolicyTrainConfig(batch_size=8, lr=1e-3, steps=30, ema_start=10, log_every=5, ckpt_every=15),
            )
        if name == "cpu":
            return (
                cls(horizon=h, n_exe_steps=exe, hidden_dim=128, n_layers=3, n_heads=4, mlp_ratio=2.0),
                PolicyTrainConfig(
                    batch_size=16,
                    lr=1e-3,
                    steps=10_000,
                    **CPU_RECIPE,
                    ema_start=200,
                    log_every=50,
                    ckpt_every=1000,
                ),
            )
        if name == "paper":
            return cls(horizon=h, n_exe_steps=exe), PolicyTrainConfig()
        raise ConfigError(f"unknown policy preset {name!r}; choose one of {list(PRESETS)}")


@dataclass
class PolicyTrainConfig(BasePolicyTrainConfig):
    """Optimisation of the EC-Diffuser policy (the denoiser; the representation is frozen): the fields every
    policy family shares (:class:`~dlp3d.core.policies.BasePolicyTrainConfig`) at EC-Diffuser's defaults."""

    batch_size: int = doc(512, "windows per step (the paper's table: 512; the authors' code: 16)")
    lr: float = doc(1e-4, "Adam learning rate (the paper's table: 1e-4; the authors' code: 8e-5)")
    num_workers: int = doc(0, "DataLoader workers")


PRESETS = ("smoke", "cpu", "paper")


def lr_at(cfg: PolicyTrainConfig, step: int) -> float:
    """Learning rate of optimisation step ``step`` (:meth:`BasePolicyTrainConfig.lr_at`)."""
    return cfg.lr_at(step)


def get_policy_preset(preset: str, task: str = "stack") -> tuple[ECDiffuserConfig, PolicyTrainConfig]:
    """:meth:`ECDiffuserConfig.preset` at the task's horizon and executed steps (:data:`TASK_HORIZONS`)."""
    return ECDiffuserConfig.preset(preset, *horizon_for_task(task))
