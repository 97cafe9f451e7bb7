"""The committed leaderboard numbers printed beside a fresh measurement: matched by config, then data config,
then preset, read from the committed result files themselves."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dlp3d.eval.leaderboard.reference import committed_reference, default_results_dir
from dlp3d.eval.results import read_result

GS = default_results_dir() / "recon" / "cpu" / "generic-shapes-rgb" / "3d-dlp-vc"


@pytest.fixture
def committed():
    files = sorted(GS.glob("seed*.json"))
    if not files:
        pytest.skip("no committed generic-shapes-rgb 3d-dlp-vc cpu results")
    return [read_result(f) for f in files]


@pytest.mark.slow
def test_same_config_matches_every_seed_of_it(committed):
    cfg = copy.deepcopy(committed[0]["config"])
    cfg["train"]["seed"] = 7  # another seed of the same config still matches
    cfg["data"]["root"] = "/elsewhere"  # so does another data folder
    ref = committed_reference(cfg)
    assert ref.match == "same config"
    picked = [read_result(f) for f in ref.files]
    for r in picked:  # the same model and steps, any seed; the committed seeds of this config are all in
        assert r["config"]["model"] == cfg["model"] and r["dataset"] == "generic-shapes-rgb"
        assert r["config"]["train"]["steps"] == cfg["train"]["steps"] and r["protocol"] == "recon"
    assert {r["seed"] for r in picked} == {
        r["seed"] for r in committed if r["config"]["model"] == cfg["model"]
    }
    mean, std, n = ref.metrics["fg_ari"]
    assert n == len(picked) and mean == pytest.approx(
        np.mean([r["metrics"]["fg_ari"]["mean"] for r in picked])
    )


def test_another_model_config_falls_back_to_the_same_data_and_says_so(committed):
    cfg = copy.deepcopy(committed[0]["config"])
    # the field's current name, or its former one in result files written before the rename
    key = "n_particles" if "n_particles" in cfg["model"] else "num_particles"
    cfg["model"][key] = 999
    ref = committed_reference(cfg)
    assert ref.match == "same data config" and ref.metrics["masked_psnr"][2] == len(ref.files) > 0


@pytest.mark.slow
def test_nothing_matches_another_dataset_or_a_missing_folder(committed, tmp_path):
    cfg = copy.deepcopy(committed[0]["config"])
    cfg["data"]["dataset"] = "no-such-dataset"
    assert committed_reference(cfg).match == "none" and committed_reference(cfg).metrics == {}
    assert committed_reference(committed[0]["config"], tmp_path / "absent").metrics == {}
