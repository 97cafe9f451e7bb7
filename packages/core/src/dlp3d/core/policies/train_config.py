"""The optimisation config every policy family shares: the fields :func:`~dlp3d.core.policies.train_policy`
reads, and the learning-rate schedule as a pure function of the step.

A family subclasses :class:`BasePolicyTrainConfig` (as its model config subclasses
:class:`~dlp3d.core.config.Config`), redeclaring the fields whose defaults are its own (batch size, learning
rate, ...). The schedule, the held-out demos and the checkpoint choice are therefore the same fields, with the
same meaning and checks, in every family: a baseline is trained the way ours is.
"""

from __future__ import annotations

from dataclasses import dataclass

from dlp3d.core.config import Config, ConfigError, doc
from dlp3d.core.train.schedule import lr_at as schedule_lr_at

__all__ = ["BasePolicyTrainConfig", "POLICY_LR_SCHEDULES", "CHECKPOINT_CHOICES", "CPU_RECIPE"]

#: learning-rate schedules of a policy (after the optional linear warm-up)
POLICY_LR_SCHEDULES = ("constant", "cosine")
#: which weights plan the rollouts
CHECKPOINT_CHOICES = ("last", "heldout")
#: the learning recipe every family's ``cpu`` preset trains with (each sets its own size, rate and steps):
#: 500 linear warm-up steps, cosine decay to 1e-5, the last 10 demos held out for ``action_fit``
CPU_RECIPE = {"lr_schedule": "cosine", "warmup_steps": 500, "lr_min": 1e-5, "heldout_demos": 10}


@dataclass
class BasePolicyTrainConfig(Config):
    """Optimisation of a policy (the representation, if any, is frozen)."""

    batch_size: int = doc(512, "windows per step")
    lr: float = doc(1e-4, "AdamW learning rate (the peak, after the warm-up)")
    weight_decay: float = doc(0.0, "AdamW weight decay")
    steps: int = doc(200_000, "optimisation steps")
    ema_decay: float = doc(0.995, "EMA decay of the weights used for planning")
    ema_start: int = doc(
        1000, "steps before the EMA starts tracking (copied from the live weights until then)"
    )
    lr_schedule: str = doc(
        "constant",
        "'constant' or 'cosine' (decay to lr_min at the last step), after the warm-up",
        compat="constant",
    )
    warmup_steps: int = doc(0, "linear learning-rate warm-up steps (0: none)", compat=0)
    lr_min: float = doc(0.0, "final learning rate of the cosine schedule", compat=0.0)
    heldout_demos: int = doc(
        0,
        "the last N demos are held out of training; action_fit is measured on their windows at every "
        "checkpoint and reported (0: none held out, action_fit on training windows)",
        compat=0,
    )
    checkpoint_choice: str = doc(
        "last",
        "which weights plan the rollouts: 'last' (the final EMA weights) or 'heldout' (the checkpoint whose "
        "held-out action_fit ratio was lowest; needs heldout_demos > 0; kept in <run>/best/ and recorded in "
        "the result's extra.checkpoint_choice)",
        compat="last",
    )
    grad_clip: float = doc(1.0, "gradient-norm clip; 0 disables")
    log_every: int = doc(100, "steps between progress-bar loss updates / loss-history entries")
    ckpt_every: int = doc(5000, "steps between checkpoints (atomic; resume continues from the last)")
    bf16: bool = doc(False, "bf16 autocast of the forward pass (CPU AMX / AVX-512-BF16, CUDA)")
    compile: bool = doc(
        False,
        "torch.compile (inductor) the family's training networks (BasePolicy.compile_modules) for the "
        "training steps: fused element-wise work, up to about a tenth less time per step on a CPU (most "
        "where the step is small) for a compile of up to a minute per shape (cached after); needs a C++ "
        "compiler on CPU; the numbers differ from eager training at rounding level, so it is part of the "
        "config",
        compat=False,
    )
    seed: int = doc(0, "training seed (data order, noise, init)")

    def validate(self) -> None:
        name = type(self).__name__
        for f in ("batch_size", "steps", "log_every", "ckpt_every"):
            if getattr(self, f) <= 0:
                raise ConfigError(f"{name}.{f}: must be positive, got {getattr(self, f)}")
        if self.lr_schedule not in POLICY_LR_SCHEDULES:
            raise ConfigError(f"{name}.lr_schedule: {self.lr_schedule!r} not in {list(POLICY_LR_SCHEDULES)}")
        if self.warmup_steps < 0 or self.heldout_demos < 0 or self.lr_min < 0:
            raise ConfigError(f"{name}: warmup_steps, heldout_demos and lr_min must be >= 0")
        if self.checkpoint_choice not in CHECKPOINT_CHOICES:
            raise ConfigError(
                f"{name}.checkpoint_choice: {self.checkpoint_choice!r} not in {list(CHECKPOINT_CHOICES)}"
            )
        if self.checkpoint_choice == "heldout" and self.heldout_demos == 0:
            raise ConfigError(
                f"{name}.checkpoint_choice='heldout' needs held-out demos: set heldout_demos > 0"
            )
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"{name}.ema_decay: must be in [0, 1), got {self.ema_decay}")

    def lr_at(self, step: int) -> float:
        """Learning rate of optimisation step ``step`` (0-based: the step about to be taken).

        Linear warm-up from ``lr / warmup_steps`` to ``lr`` over the first ``warmup_steps`` steps, then
        ``constant`` (``lr``) or ``cosine`` (from ``lr`` at the end of the warm-up to ``lr_min`` at
        ``steps``): the representation trainer's schedules (:func:`dlp3d.core.train.schedule.lr_at`)."""
        return schedule_lr_at(
            step,
            lr=self.lr,
            steps=self.steps,
            schedule=self.lr_schedule,
            warmup_steps=self.warmup_steps,
            lr_min=self.lr_min,
        )
