"""Learning-rate schedules shared by every trainer (representation and policy).

A schedule is a pure function of the step, so a resumed run follows the same schedule and two configs can be
compared step by step (:func:`same_lr_history`). The paper trains 3D-DLP at a fixed learning rate
(``constant``, the default).

- ``constant``: ``lr`` at every step (after the optional warm-up).
- ``cosine``: from ``lr`` at the end of the warm-up to ``lr_min`` at ``steps``.
- ``wsd`` (warm-up, stable, decay): ``lr`` until the last ``decay_steps`` steps, then linearly down towards
  ``lr_min``. Its stable phase is the ``constant`` schedule, so a constant-rate run can be branched at any
  checkpoint before the decay and finished with the decay (the trainer accepts that resume only where every
  past step's rate is the same).
"""

from __future__ import annotations

import math

__all__ = ["LR_SCHEDULES", "lr_at", "same_lr_history"]

LR_SCHEDULES = ("constant", "cosine", "wsd")


def lr_at(
    step: int,
    *,
    lr: float,
    steps: int,
    schedule: str = "constant",
    warmup_steps: int = 0,
    lr_min: float = 0.0,
    decay_steps: int = 0,
) -> float:
    """Learning rate of optimisation step ``step`` (0-based: the step about to be taken) of a ``steps``-step
    run. Linear warm-up from ``lr / warmup_steps`` to ``lr`` over the first ``warmup_steps`` steps, then the
    ``schedule`` (module docstring). ``decay_steps`` is read by ``wsd`` only."""
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"learning-rate schedule {schedule!r} not in {list(LR_SCHEDULES)}")
    if warmup_steps > 0 and step < warmup_steps:
        return lr * (step + 1) / warmup_steps
    if schedule == "constant":
        return lr
    if schedule == "cosine":
        span = max(1, steps - warmup_steps)
        p = min(1.0, (step - warmup_steps) / span)
        return lr_min + 0.5 * (lr - lr_min) * (1.0 + math.cos(math.pi * p))
    start = max(warmup_steps, steps - decay_steps)
    if step < start:
        return lr
    p = min(1.0, (step - start) / max(1, steps - start))
    return lr + (lr_min - lr) * p


def same_lr_history(a: dict, b: dict, upto: int) -> int | None:
    """The first step ``< upto`` at which two schedules (keyword dicts for :func:`lr_at`) give different
    rates, or None if steps ``0 … upto-1`` all have the same rate."""
    for t in range(upto):
        if lr_at(t, **a) != lr_at(t, **b):
            return t
    return None
