"""Offline check of a trained policy (any family): how well its plans reproduce demonstration actions.

Success rates at small budgets are often 0 %, which does not say whether the policy learned anything. This
measures the imitation itself, without an environment: for windows of the demonstrations, plan from the
window's first observation (exactly as a rollout does) and compare the first ``n_exe_steps`` planned actions
with the demonstrated ones. The reference is a constant predictor, the demonstrations' mean action:
``ratio < 1`` means the plans follow the demonstrations better than their average action does.

A family supplies how a window's batch becomes the observation its ``predict_action`` takes, and its action
normaliser (errors are measured in normalised units, per-dimension z-scores in both families, so ratios
compare across families).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch

from .base import BasePolicy, PolicyWindows

__all__ = ["action_fit"]


@torch.no_grad()
def action_fit(
    policy: BasePolicy,
    windows: PolicyWindows,
    *,
    observe: Callable[[Mapping[str, torch.Tensor]], dict[str, torch.Tensor]],
    normalize: Callable[[torch.Tensor], torch.Tensor],
    mean_action: torch.Tensor,
    n_windows: int = 64,
    batch_size: int = 32,
    seed: int = 0,
) -> dict[str, Any]:
    """Planned vs demonstrated actions over ``n_windows`` windows drawn (seeded) from ``windows``.

    ``observe(batch)``: the observation of each window's first step (``predict_action``'s input);
    ``normalize(actions [..., A])``: the policy's action normaliser; ``mean_action [A]``: the demonstrations'
    mean action (raw units). Errors are averaged over the executed slots ``[:, :n_exe_steps]`` and the action
    dimensions. Returns::

        {"n_windows", "action_l1"         # mean |planned - demo|
         "mean_action_l1"                  # mean |demo mean action - demo|
         "ratio"                           # action_l1 / mean_action_l1
         "per_dim_l1": [A], "gripper_sign_agreement" (last action dimension; None for A < 2)}
    """
    if len(windows) == 0:
        raise ValueError("action_fit: no windows")
    g = torch.Generator().manual_seed(seed)
    n = min(n_windows, len(windows))
    pick = torch.randperm(len(windows), generator=g)[:n]
    exe = policy.cfg.n_exe_steps
    dev = next(policy.parameters()).device
    mean_action = mean_action.float().to(dev)
    err, base, agree = [], [], []
    for i in range(0, n, batch_size):
        batch = {k: v.to(dev) for k, v in windows.batch(pick[i : i + batch_size], generator=g).items()}
        planned = policy.predict_action(observe(batch), generator=g)
        demo = batch["action"][:, :exe]
        want = normalize(demo)
        got = normalize(planned[:, :exe].float())
        ref = normalize(mean_action.expand_as(demo))
        err.append((got - want).abs().flatten(0, 1))
        base.append((ref - want).abs().flatten(0, 1))
        agree.append(torch.sign(planned[:, :exe, -1]) == torch.sign(demo[:, :, -1]))
    e, b = torch.cat(err), torch.cat(base)
    a_l1, m_l1 = float(e.mean()), float(b.mean())
    return {
        "n_windows": n,
        "action_l1": a_l1,
        "mean_action_l1": m_l1,
        "ratio": a_l1 / m_l1 if m_l1 > 0 else float("nan"),
        "per_dim_l1": [float(x) for x in e.mean(0)],
        "gripper_sign_agreement": float(torch.cat(agree).float().mean()) if e.shape[-1] >= 2 else None,
    }
