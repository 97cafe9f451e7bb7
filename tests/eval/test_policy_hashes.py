"""Pins the policy config hashes of every method's presets: they name the checkpoint folders
(``policy_dir``, ``state_policy_dir``, ``<model hash>-<train hash>``) and the results' ``config_hash``, so a
refactor that changes one would orphan every trained policy and committed result.

The values were computed on the code before the policy interface / registry refactor (issue 22). The
EC-Diffuser ``cpu`` training hash moved once on purpose, when that preset became the converging learner
(2026-12-21: ``2cb002370315`` -> ``7799df196f35``, the hash of the committed 10 000-step rows, whose folders
it reuses), and the EquiDiff ``cpu`` one when that preset took the same recipe (warm-up + cosine decay, 10
held-out demos, 6000 steps; ``6238732c601a`` -> ``ef5fd3a4f7b0``; no EquiDiff result had been committed)."""

import pytest

from dlp3d.eval.protocols.policy import METHODS, policy_configs

PINNED = {
    ("3d-dlp", "smoke", "stack"): "3a8e3a062356-b4f2234f6904",
    ("3d-dlp", "smoke", "threading"): "3a8e3a062356-b4f2234f6904",
    ("3d-dlp", "smoke", "kitchen"): "3a8e3a062356-b4f2234f6904",
    ("3d-dlp", "cpu", "stack"): "836c046b4b50-7799df196f35",
    ("3d-dlp", "cpu", "threading"): "9379ff70d633-7799df196f35",
    ("3d-dlp", "cpu", "kitchen"): "7c72d8dc232c-7799df196f35",
    ("3d-dlp", "paper", "stack"): "6e3e06921c2c-aa3e89335d61",
    ("3d-dlp", "paper", "threading"): "a01a61555e2f-aa3e89335d61",
    ("3d-dlp", "paper", "kitchen"): "5df0bf47782d-aa3e89335d61",
    ("2d-dlp", "smoke", "stack"): "3a8e3a062356-b4f2234f6904",
    ("2d-dlp", "smoke", "threading"): "3a8e3a062356-b4f2234f6904",
    ("2d-dlp", "smoke", "kitchen"): "3a8e3a062356-b4f2234f6904",
    ("2d-dlp", "cpu", "stack"): "836c046b4b50-7799df196f35",
    ("2d-dlp", "cpu", "threading"): "9379ff70d633-7799df196f35",
    ("2d-dlp", "cpu", "kitchen"): "7c72d8dc232c-7799df196f35",
    ("2d-dlp", "paper", "stack"): "6e3e06921c2c-aa3e89335d61",
    ("2d-dlp", "paper", "threading"): "a01a61555e2f-aa3e89335d61",
    ("2d-dlp", "paper", "kitchen"): "5df0bf47782d-aa3e89335d61",
    ("2d-dlp-mv", "smoke", "stack"): "3a8e3a062356-b4f2234f6904",
    ("2d-dlp-mv", "smoke", "threading"): "3a8e3a062356-b4f2234f6904",
    ("2d-dlp-mv", "smoke", "kitchen"): "3a8e3a062356-b4f2234f6904",
    ("2d-dlp-mv", "cpu", "stack"): "836c046b4b50-7799df196f35",
    ("2d-dlp-mv", "cpu", "threading"): "9379ff70d633-7799df196f35",
    ("2d-dlp-mv", "cpu", "kitchen"): "7c72d8dc232c-7799df196f35",
    ("2d-dlp-mv", "paper", "stack"): "6e3e06921c2c-aa3e89335d61",
    ("2d-dlp-mv", "paper", "threading"): "a01a61555e2f-aa3e89335d61",
    ("2d-dlp-mv", "paper", "kitchen"): "5df0bf47782d-aa3e89335d61",
    ("equidiff", "smoke", "stack"): "05ea1e7cdb32-cc1668aa8081",
    ("equidiff", "smoke", "threading"): "05ea1e7cdb32-cc1668aa8081",
    ("equidiff", "smoke", "kitchen"): "05ea1e7cdb32-cc1668aa8081",
    ("equidiff", "cpu", "stack"): "17a7048ab4a5-ef5fd3a4f7b0",
    ("equidiff", "cpu", "threading"): "244b3b96e2f7-ef5fd3a4f7b0",
    ("equidiff", "cpu", "kitchen"): "323a85698b45-ef5fd3a4f7b0",
    ("equidiff", "paper", "stack"): "7d9ded7d5c22-f1a8d7385dc4",
    ("equidiff", "paper", "threading"): "a5c56e33bfd5-f1a8d7385dc4",
    ("equidiff", "paper", "kitchen"): "0e5edd6da0be-f1a8d7385dc4",
    ("oracle", "smoke", "stack"): "3a8e3a062356-b4f2234f6904",
    ("oracle", "smoke", "threading"): "3a8e3a062356-b4f2234f6904",
    ("oracle", "smoke", "kitchen"): "3a8e3a062356-b4f2234f6904",
    ("oracle", "cpu", "stack"): "836c046b4b50-7799df196f35",
    ("oracle", "cpu", "threading"): "9379ff70d633-7799df196f35",
    ("oracle", "cpu", "kitchen"): "7c72d8dc232c-7799df196f35",
    ("oracle", "paper", "stack"): "6e3e06921c2c-aa3e89335d61",
    ("oracle", "paper", "threading"): "a01a61555e2f-aa3e89335d61",
    ("oracle", "paper", "kitchen"): "5df0bf47782d-aa3e89335d61",
}


def test_every_method_is_pinned():
    assert {m for m, _, _ in PINNED} == set(METHODS)


@pytest.mark.parametrize("key", sorted(PINNED))
def test_preset_hashes_unchanged(key):
    method, preset, task = key
    mcfg, tcfg = policy_configs(method, preset, task)
    assert f"{mcfg.hash()}-{tcfg.hash()}" == PINNED[key]


def test_data_set_fields_hash_unchanged():
    """The fields the protocol sets from the data (token widths, EquiDiff's rotation centre)."""
    ec, _ = policy_configs("3d-dlp", "cpu", "stack")
    assert ec.replace(particle_dim=12, bg_dim=4, action_dim=7, proprio_dim=10).hash() == "120327c8564f"
    eq, _ = policy_configs("equidiff", "cpu", "stack")
    assert eq.replace(rotation_center_xy=[0.0, 0.25]).hash() == "072728b31efc"
