"""EC-Diffuser's offline check: :func:`dlp3d.core.policies.fit.action_fit` on token windows (plan from slot
0's particles / proprio / background, and the language tokens where the policy has them)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from dlp3d.core.policies.fit import action_fit as family_action_fit

from .modeling_ec_diffuser import ECDiffuserPolicy
from .windows import WindowSampler

__all__ = ["action_fit"]


def _observe(batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Slot 0 of the observed streams, and the window's language tokens (not a stream: the whole window's)."""
    obs = {k: batch[k][:, 0] for k in ("particles", "proprio", "bg") if k in batch}
    obs.update({k: batch[k] for k in ("lang", "lang_mask") if k in batch})
    return obs


def action_fit(
    policy: ECDiffuserPolicy,
    windows: WindowSampler,
    *,
    n_windows: int = 64,
    batch_size: int = 32,
    seed: int = 0,
) -> dict[str, Any]:
    """Planned vs demonstrated actions over ``n_windows`` seeded windows, in the policy's normalised action
    units (z-scores per dimension); the reference is the demonstrations' mean action. The keys of
    :func:`dlp3d.core.policies.fit.action_fit`."""
    mean_action = torch.cat([e["action"] for e in windows.episodes()]).float().mean(0)
    return family_action_fit(
        policy,
        windows,
        observe=_observe,
        normalize=lambda a: policy.normalizer.normalize("action", a),
        mean_action=mean_action,
        n_windows=n_windows,
        batch_size=batch_size,
        seed=seed,
    )
