"""Sizes of the policy protocol's named presets (``smoke``, ``cpu``, ``paper``): demos, grid, rollouts.

Kept apart from :mod:`dlp3d.eval.protocols.policy` (which imports torch and the policy stack) so that the
CLI's ``--help`` can state the presets without paying for those imports.
"""

from __future__ import annotations

from dataclasses import dataclass

from dlp3d.core.config import Config, ConfigError, doc

__all__ = ["PolicySuitePreset", "get_suite_preset"]


@dataclass
class PolicySuitePreset(Config):
    """Sizes of one preset of the protocol (per task)."""

    n_demos: int = doc(200, "demonstrations per task for the policy (paper: 200 MimicGen D0 demos)")
    resolution: int = doc(64, "voxel grid side (3d-dlp, equidiff)")
    image_size: int = doc(128, "camera image side of the capture (2d methods resize to their model's size)")
    n_rollouts: int = doc(50, "rollouts per seed (paper: 50)")
    seeds: list[int] = doc(lambda: [42, 123, 456], "evaluation seeds", factory=True)
    max_steps: int = doc(500, "environment steps per rollout at most")
    demo_noise: float = doc(
        0.0,
        "std of the Gaussian noise on the scripted demonstrator's executed arm actions (DART; the recorded "
        "labels are the clean actions); 0: noise-free demonstrations",
        compat=0.0,
    )
    probe_max_error: float = doc(
        0.02,
        "token probe gate (dlp3d.policy.probe): no policy is trained and no rollout run when the objects' "
        "positions read out of the tokens of held-out demos are off by more than this (metres, worst "
        "object's RMSE; 0: measured and recorded, never refused)",
        compat=0.02,
    )


def get_suite_preset(preset: str) -> PolicySuitePreset:
    """Sizes of a named preset.

    - ``smoke``: minutes; 3 demos, 16³, 1 rollout of 16 steps per seed (tests, CI).
    - ``cpu``: one task × one method in under two hours on one CPU thread: 200 scripted demos with DART
      noise 0.1 on the executed arm actions (clean labels; ≈ 22 000 frames, the policy preset holds the last
      10 out), 32³ grids, 128² captures (2D models get them resized to their 64²), 10 rollouts per seed (30
      per method over the 3 seeds, 500 steps max each). 20 noise-free demos (the preset before 2026-12-21)
      left even ground-truth tokens at 1 / 15. Stage costs: docs/POLICY.md.
    - ``paper``: the paper's counts (200 demos, 64³, 50 rollouts per seed).
    """
    if preset == "smoke":  # the probe of 3 demos' tokens is recorded, not a gate
        return PolicySuitePreset(
            n_demos=3, resolution=16, image_size=64, n_rollouts=1, max_steps=16, probe_max_error=0.0
        )
    if preset == "cpu":
        return PolicySuitePreset(
            n_demos=200, resolution=32, image_size=128, n_rollouts=10, max_steps=500, demo_noise=0.1
        )
    if preset == "paper":
        return PolicySuitePreset()
    raise ConfigError(f"unknown preset {preset!r}; choose smoke, cpu or paper")
