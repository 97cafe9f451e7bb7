"""The interface of a policy family (the model the policy trainer, the checkpoints and the protocols call).

Modelled on Diffusion Policy's small base classes (``predict_action``, ``set_normalizer``) and LeRobot's
``PreTrainedPolicy`` (a class that names its config class and is found by name). A family is one
:class:`BasePolicy` subclass that declares:

- ``name``: the registry name, also the ``run_config.kind`` of its checkpoints (``"ec-diffuser"``);
- ``label``: its name in messages (``"EC-Diffuser"``);
- ``config_class`` / ``train_config_class``: :class:`dlp3d.core.config.Config` dataclasses; the model config
  owns the presets, ``config_class.preset(name, horizon, n_exe_steps) -> (model config, train config)``,
  and names in ``config_class.data_fields`` (a frozenset) the fields the protocol sets from the training data
  (token widths, a grid centre), which no preset sets and no drift check compares;
  the train config has the fields the trainer reads (``batch_size``, ``steps``, ``lr``, ``weight_decay``,
  ``ema_start``, ``ema_decay``, ``grad_clip``, ``log_every``, ``ckpt_every``, ``bf16``, ``compile``,
  ``seed``) and ``lr_at(step)``, the learning rate of a step (a pure function of the step, so resuming is
  exact);
- ``windows_class``: the training-window sampler, ``windows_class(episodes, horizon)``
  (:class:`PolicyWindows`);
- ``compile_modules``: the names of the submodules the training step runs through (the live networks, not
  the EMA copy), compiled in place when the train config asks for ``compile``.

The normaliser is part of the module's state (buffers), so it is saved and restored with the weights.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any, ClassVar, Protocol

import torch
from torch import nn

__all__ = ["BasePolicy", "PolicyWindows"]


class PolicyWindows(Protocol):
    """Training windows of one family: ``len(windows)`` windows; ``batch(indices [B], generator)`` returns
    the raw (unnormalised) batch its policy's ``compute_loss`` takes, e.g. ``action [B, H, A]``."""

    horizon: int

    def __len__(self) -> int: ...

    def batch(
        self, indices: torch.Tensor, generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]: ...


class BasePolicy(nn.Module):
    """A diffusion policy over windows of ``H`` actions (execute the first ``cfg.n_exe_steps``)."""

    name: ClassVar[str]
    label: ClassVar[str]
    config_class: ClassVar[type]
    train_config_class: ClassVar[type]
    windows_class: ClassVar[type]
    compile_modules: ClassVar[tuple[str, ...]] = ()

    cfg: Any

    def fit_normalizer(self, windows: PolicyWindows) -> None:
        """Fits the normaliser's statistics on the training windows (before the first step)."""
        raise NotImplementedError

    def compute_loss(
        self, batch: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> dict[str, torch.Tensor]:
        """Training loss of a raw batch: ``loss`` (scalar) and any further terms, all logged."""
        raise NotImplementedError

    def predict_action(
        self, obs: Mapping[str, torch.Tensor], generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Actions ``[B, H, A]`` (raw units) planned with the EMA weights from one observation per entry."""
        raise NotImplementedError

    def trainable_parameters(self) -> Iterable[nn.Parameter]:
        """The parameters the optimiser updates (not the EMA copy, not a frozen encoder)."""
        raise NotImplementedError

    def update_ema(self, decay: float) -> None:
        """``ema <- decay * ema + (1 - decay) * live`` (decay 0 copies the live weights)."""
        raise NotImplementedError

    def action_fit(self, windows: PolicyWindows) -> dict[str, Any] | None:
        """Offline imitation check on windows (planned vs demonstrated actions, with a ``ratio`` to the mean
        action's error), logged on held-out windows at every checkpoint; None: the family has none."""
        return None
