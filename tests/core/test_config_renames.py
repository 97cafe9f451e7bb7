"""One name per concept across the particle families (issue #22): renamed config fields (``renamed_from``).

Saved configs and result files with the former names still load (mapped, with a warning naming the new
field), an override with a former name is an error naming the new one, and every hash stays what it was: the
hashes are pinned here to the values computed before the rename, and the committed result files still
reproduce their recorded ``config_hash``, ``config_key`` and checkpoint folder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest

from dlp3d.core.config import (
    Config,
    ConfigError,
    ConfigRenamedWarning,
    apply_overrides,
    compat_values,
    config_diff,
    config_hash,
    doc,
    from_dict,
    renamed_fields,
    upgrade_dict,
    upgrade_override,
)
from dlp3d.core.models.image.config import DLP2DConfig, DLP3DDConfig
from dlp3d.core.models.voxel.config import DLP3DVoxelConfig
from dlp3d.core.presets import get_run_config
from dlp3d.core.train.config import RESULT_INVARIANT_FIELDS, RunConfig, run_key, upgrade_run_dict

RESULTS = Path(__file__).resolve().parents[2] / "leaderboard" / "results"


@dataclass
class Old(Config):
    num_particles: int = doc(16, "M")
    prior_t_a: float = doc(0.01, "a")
    prior_t_b: float = doc(0.01, "b")


@dataclass
class New(Config):
    n_particles: int = doc(16, "M", renamed_from="num_particles")
    transparency_prior: tuple[float, float] = doc(
        (0.01, 0.01), "(a, b)", renamed_from=("prior_t_a", "prior_t_b")
    )


@dataclass
class Outer(Config):
    model: New = doc(New, "nested", factory=True)


def test_former_names_load_with_a_warning_naming_the_new_field():
    with pytest.warns(ConfigRenamedWarning) as caught:
        cfg = from_dict(New, {"num_particles": 4, "prior_t_a": 0.5, "prior_t_b": 2.0})
    assert [str(w.message) for w in caught] == [
        "New.num_particles was renamed to n_particles; reading it as n_particles",
        "New.prior_t_a/New.prior_t_b was renamed to transparency_prior; reading it as transparency_prior",
    ]
    assert cfg == New(n_particles=4, transparency_prior=(0.5, 2.0))
    with pytest.warns(ConfigRenamedWarning, match=r"New\.prior_t_b was renamed to transparency_prior"):
        half = from_dict(New, {"prior_t_b": 2.0})  # an absent former item: the default's
    assert half.transparency_prior == (0.01, 2.0)
    with pytest.warns(ConfigRenamedWarning, match=r"Outer\.model\.num_particles was renamed to n_particles"):
        assert from_dict(Outer, {"model": {"num_particles": 3}}).model.n_particles == 3


def test_both_the_former_and_the_new_name_is_an_error_naming_both():
    with pytest.raises(ConfigError, match=r"both 'num_particles' \(the former name\) and 'n_particles'"):
        from_dict(New, {"num_particles": 4, "n_particles": 5})
    with pytest.raises(ConfigError, match="'prior_t_a'.*'transparency_prior'"):
        upgrade_dict(New, {"prior_t_a": 1.0, "transparency_prior": [1.0, 1.0]})


def test_an_override_with_a_former_name_is_an_error_naming_the_new_field():
    with pytest.raises(ConfigError, match=r"^model\.num_particles was renamed to model\.n_particles$"):
        apply_overrides(Outer(), ["model.num_particles=3"])
    with pytest.raises(ConfigError, match=r"prior_t_b was renamed to transparency_prior \(item 1"):
        apply_overrides(New(), ["prior_t_b=3"])
    assert apply_overrides(Outer(), ["model.n_particles=3"]).model.n_particles == 3
    # a recorded override (a result file's) is rewritten to the new name, so its command still runs
    assert upgrade_override(Outer(), "model.num_particles=3") == "model.n_particles=3"
    assert upgrade_override(Outer(), "model.prior_t_a=3") == "model.prior_t_a=3"  # one item of a tuple
    assert upgrade_override(None, "model.num_particles=3") == "model.num_particles=3"


def test_the_hash_writes_renamed_fields_under_their_former_names():
    assert config_hash(New(n_particles=4, transparency_prior=(0.5, 2.0))) == config_hash(
        Old(num_particles=4, prior_t_a=0.5, prior_t_b=2.0)
    )
    assert renamed_fields(Outer()) == {
        "model.n_particles": "num_particles",
        "model.transparency_prior": ("prior_t_a", "prior_t_b"),
    }
    stored = {"model": {"num_particles": 4, "prior_t_a": 0.5, "prior_t_b": 2.0}}
    now = Outer(New(4, (0.5, 2.0))).to_dict()
    assert upgrade_dict(Outer(), stored) == upgrade_dict(Outer, stored) == now
    assert not config_diff(upgrade_dict(Outer(), stored), now)


def test_the_particle_families_share_the_names():
    vox, img = DLP3DVoxelConfig(), DLP3DDConfig()
    for name in ("n_particles", "n_proposals", "glimpse_ratio", "fg_mults", "bg_mults"):
        assert hasattr(vox, name) and hasattr(img, name), name
    for name in ("offset_prior_std", "scale_prior_std", "transparency_prior"):
        assert hasattr(vox, name) and hasattr(img, name), name
    assert vox.transparency_prior == img.transparency_prior == (0.01, 0.01)
    with pytest.raises(ConfigError, match="transparency_prior: Beta concentrations must be > 0"):
        from_dict(DLP3DVoxelConfig, {"transparency_prior": [0.0, 0.01]})
    assert DLP3DVoxelConfig(transparency_prior=[0.5, 0.5]).transparency_prior == (0.5, 0.5)


def test_a_voxel_config_with_the_former_names_loads_mapped():
    old = {
        "num_particles": 8,
        "num_proposals": 27,
        "anchor_s": 0.125,
        "prior_offset_std": 0.1,
        "prior_scale_std": 0.15,
        "prior_t_a": 0.02,
        "prior_t_b": 0.03,
    }
    with pytest.warns(ConfigRenamedWarning) as caught:
        cfg = DLP3DVoxelConfig.from_dict(old)
    said = " | ".join(str(w.message) for w in caught)
    for new in ("n_particles", "n_proposals", "glimpse_ratio", "offset_prior_std", "scale_prior_std"):
        assert f"was renamed to {new}" in said
    assert "prior_t_a/DLP3DVoxelConfig.prior_t_b was renamed to transparency_prior" in said
    assert (cfg.n_particles, cfg.n_proposals, cfg.glimpse_ratio) == (8, 27, 0.125)
    assert (cfg.offset_prior_std, cfg.scale_prior_std, cfg.transparency_prior) == (0.1, 0.15, (0.02, 0.03))
    with pytest.warns(ConfigRenamedWarning) as caught:
        img = DLP2DConfig.from_dict({"fg_ch_mult": [1, 2, 4], "bg_ch_mult": [1, 1, 2, 2, 4]})
    assert [str(w.message).split(";")[0] for w in caught] == [
        "DLP2DConfig.fg_ch_mult was renamed to fg_mults",
        "DLP2DConfig.bg_ch_mult was renamed to bg_mults",
    ]
    assert (img.fg_mults, img.bg_mults) == ((1, 2, 4), (1, 1, 2, 2, 4))


def test_a_former_name_on_the_command_line_is_an_error_naming_the_new_one(capsys):
    with pytest.raises(ConfigError, match=r"^model\.anchor_s was renamed to model\.glimpse_ratio$"):
        get_run_config("3d-dlp-vc", "generic-shapes-rgb", "cpu", ["model.anchor_s=0.125"])
    with pytest.raises(ConfigError, match=r"^model\.fg_ch_mult was renamed to model\.fg_mults$"):
        get_run_config("3d-dlp-d", "generic-shapes-rgbd", "cpu", ["model.fg_ch_mult=[1,2,4]"])
    from dlp3d.eval.cli import main

    argv = ["train", "--model", "3d-dlp-vc", "--dataset", "generic-shapes-rgb", "--preset", "cpu"]
    assert main([*argv, "--set", "model.num_particles=8", "--print-config"]) == 2
    assert "model.num_particles was renamed to model.n_particles" in capsys.readouterr().err
    assert main([*argv, "--set", "model.n_particles=8", "--print-config"]) == 0
    assert "n_particles = 8" in capsys.readouterr().out


# Computed before the rename (main at 3124938); a rename must leave every one of them as it was.
MODEL_HASHES = {
    DLP3DVoxelConfig: "b13afbcb0845",
    DLP2DConfig: "9fad43180338",
    DLP3DDConfig: "6635dd33b832",
}
RUN_KEYS = {  # (model, dataset, preset): (config_hash, run_key)
    # 3000 -> 8000 steps at ba1c1e6 (a preset change, not a rename): was ("f328c92f79bd", "4ed66523e05a")
    # K 27 -> 16 on 2026-12-21 evening (a preset change): was ("45a1949130a9", "6e3374166358")
    ("3d-dlp-vc", "mimicgen", "cpu"): ("1c4c96be2f55", "b9cdaaaa65f3"),
    # 3000 -> 8000 steps on 2026-12-21 (a preset change): was ("55e11a9d0638", "5d163451382b")
    # K 27 -> 16 on 2026-12-21 evening (a preset change): was ("fb626a36d843", "e17f469c1d61")
    ("3d-dlp-v", "mimicgen-occ", "cpu"): ("4eef0b2d38b0", "ed8b117cb8be"),
    ("3d-dlp-d", "generic-shapes-rgbd", "cpu"): ("5160c953b469", "fed9807712b4"),
    ("3d-dlp-d", "mimicgen-rgbd", "cpu"): ("0b4df6157559", "6977473a1ae8"),
    ("2d-dlp", "2d-generic-shapes", "cpu"): ("5414c5a3aa98", "420b5c01eac7"),
    ("3d-dlp-vc", "generic-shapes-rgb", "paper"): ("48a13bfd0707", "d5ec51affe2f"),
    ("3d-dlp-v", "generic-shapes-occ", "smoke"): ("f81fe53539a2", "3c90a1c5a03f"),
    ("2d-dlp", "2d-generic-shapes", "paper"): ("c8b357fbc7d2", "78a3484da4ea"),
}


def test_the_hashes_are_those_from_before_the_rename():
    assert {cls: cls().hash() for cls in MODEL_HASHES} == MODEL_HASHES
    assert DLP3DVoxelConfig(variant="occ").hash() == "b6b00defea22"
    got = {}
    for m, d, p in RUN_KEYS:
        cfg = get_run_config(m, d, p)
        got[m, d, p] = (cfg.hash(), run_key(cfg))
    assert got == RUN_KEYS


# committed result files written before the renames (the GenericShapes VC / V rows were re-run on
# 2026-12-21 with the current names, so these stand in for them)
COMMITTED = [
    "recon/cpu/robosuite-objects/3d-dlp-vc/seed0.json",
    "recon/cpu-warmup-kl/generic-shapes-occ/3d-dlp-v/seed0.json",
    "recon/cpu-rgbd-warmup/generic-shapes-rgbd/3d-dlp-d/seed0.json",
    "ablate/particles/cpu/generic-shapes-rgb/3d-dlp-vc@M=40/seed0.json",
    "ablate/glimpse/cpu/generic-shapes-rgb/3d-dlp-vc@glimpse_0.125/seed0.json",
]


@pytest.mark.parametrize("name", COMMITTED)
def test_a_committed_result_with_the_former_names_keeps_its_hash_key_and_checkpoint(name):
    from dlp3d.eval.protocols.labels import record_label_fields

    f = RESULTS / name
    if not f.exists():
        pytest.skip(f"{name} is not committed in this checkout")
    rec = json.loads(f.read_text())
    with pytest.warns(ConfigRenamedWarning):
        cfg = RunConfig.from_dict(rec["config"])
    assert cfg.hash() == rec["config_hash"]
    # the folder keyed by run_key, or by the full config hash where the run predates run_key
    assert any(f"/{k}/checkpoints/" in rec["checkpoint"] for k in (run_key(cfg), cfg.hash()))
    assert record_label_fields(rec) == {"preset_drift": rec["preset_drift"], "config_key": rec["config_key"]}
    compat = compat_values(cfg)  # fields added since the run are absent from its record
    assert not config_diff(upgrade_run_dict(rec["config"]), cfg.to_dict(), compat=compat)
    assert not config_diff(upgrade_dict(cfg, rec["config"]), cfg.to_dict(), compat=compat)


def test_todays_config_matches_the_committed_old_named_result():
    """The protocol's stale check and the leaderboard's config key see a committed result (former names) and
    the same run configured today (current names) as one config."""
    from dlp3d.eval.protocols.ablate import setting_overrides
    from dlp3d.eval.protocols.labels import label_fields
    from dlp3d.eval.protocols.runner import Job, result_state

    name = "ablate/particles/cpu/generic-shapes-rgb/3d-dlp-vc@M=40/seed0.json"
    if not (RESULTS / name).exists():
        pytest.skip(f"{name} is not committed in this checkout")
    rec = json.loads((RESULTS / name).read_text())
    over = setting_overrides("particles", "M=40", "generic-shapes-rgb", "cpu")
    assert over == ("model.n_particles=40", "model.n_proposals=40")
    now = get_run_config("3d-dlp-vc", "generic-shapes-rgb", "cpu", [*over, "train.seed=0"])
    was = upgrade_dict(now, rec["config"])
    assert not config_diff(was, now.to_dict(), RESULT_INVARIANT_FIELDS, compat_values(now))
    labels = label_fields(
        now.to_dict(), protocol="ablate/particles", dataset="generic-shapes-rgb", preset="cpu", setting="M=40"
    )
    assert labels == {"preset_drift": [], "config_key": rec["config_key"]}
    job = Job(
        "ablate/particles",
        "generic-shapes-rgb",
        "3d-dlp-vc",
        0,
        "cpu",
        str(RESULTS.parent),
        "t",
        "M=40",
        over,
    )
    assert result_state(job) == ("done", "")


def test_the_training_command_of_an_old_ablation_result_uses_the_new_names():
    from dlp3d.eval.pretrained import training_command

    name = "ablate/glimpse/cpu/generic-shapes-rgb/3d-dlp-vc@glimpse_0.125/seed0.json"
    if not (RESULTS / name).exists():
        pytest.skip(f"{name} is not committed in this checkout")
    rec = json.loads((RESULTS / name).read_text())
    assert rec["overrides"] == ["model.anchor_s=0.125"]
    assert training_command(rec).endswith("--set model.glimpse_ratio=0.125")


def test_todays_config_finds_its_committed_reference_numbers():
    from dlp3d.eval.leaderboard.reference import committed_reference

    f = RESULTS / "recon/cpu/generic-shapes-rgb/3d-dlp-vc/seed0.json"
    if not f.exists():
        pytest.skip("no committed generic-shapes-rgb 3d-dlp-vc cpu results")
    now = upgrade_run_dict(json.loads(f.read_text())["config"])  # its config as written today
    assert "n_particles" in now["model"] and "num_particles" not in now["model"]
    assert committed_reference(now, RESULTS).match == "same config"
