"""dlp3d-eval policy: argument validation and the up-front RLBench failure (no training happens)."""

import pytest

from dlp3d.core.config import ConfigError
from dlp3d.eval.cli import main
from dlp3d.eval.protocols.policy import (
    PAPER_METHOD,
    SUITES,
    get_suite_preset,
    preset_data_root,
    run_policy_protocol,
)


def test_rlbench10_fails_up_front(tmp_path, capsys):
    try:
        import rlbench  # noqa: F401

        pytest.skip("RLBench is installed here")
    except Exception:
        pass
    rc = main(
        [
            "policy",
            "--suite",
            "rlbench10",
            "--tasks",
            "close_jar",
            "--preset",
            "smoke",
            "--out",
            str(tmp_path),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 2 and "CoppeliaSim" in out and "PyRep" in out
    assert not any(tmp_path.iterdir())  # nothing was trained or written


def test_bad_names_are_rejected(tmp_path):
    with pytest.raises(ConfigError, match="not in suite"):
        run_policy_protocol("mimicgen12", ["close_jar"], None, "smoke", out=tmp_path)
    with pytest.raises(ConfigError, match="unknown methods"):
        run_policy_protocol("mimicgen12", ["stack"], ["peract"], "smoke", out=tmp_path)
    with pytest.raises(ConfigError, match="preset"):
        get_suite_preset("huge")
    assert main(["policy", "--suite", "mimicgen12", "--tasks", "nope", "--out", str(tmp_path)]) == 2


def test_suites_match_the_paper_tables():
    import csv
    from importlib.resources import files

    rows = list(csv.DictReader(files("dlp3d.eval.data").joinpath("paper_results.csv").open()))
    for suite, (table, tasks) in SUITES.items():
        paper_tasks = {r["dataset_or_task"] for r in rows if r["table"] == table}
        assert paper_tasks == set(tasks), suite
    methods = {r["method"] for r in rows if r["table"] == "policy_mimicgen12"}
    from dlp3d.policy.methods import POLICY_METHODS

    assert {PAPER_METHOD[n] for n, m in POLICY_METHODS.items() if m.in_paper} == methods
    ours = [PAPER_METHOD[n] for n, m in POLICY_METHODS.items() if not m.in_paper]
    assert ours and all("not in the paper" in label for label in ours)
    sp = get_suite_preset("paper")
    assert sp.seeds == [42, 123, 456] and sp.n_rollouts == 50 and sp.max_steps == 500


def test_policy_folder_is_keyed_by_the_representation(tmp_path):
    """The policy folder names the representation checkpoint by its signed checksum: two representations
    differ, a moved copy of the same one does not; a folder named by the old path key is still found."""
    import json
    import shutil

    from dlp3d.eval.protocols.policy import policy_dir, policy_dir_name
    from dlp3d.policy.ec_diffuser import get_policy_preset

    mcfg, tcfg = get_policy_preset("smoke", "stack")
    names = []
    for run in ("a", "b"):
        step = tmp_path / run / "checkpoints" / "step_00000010"
        step.mkdir(parents=True)
        (step / "config.json").write_text(json.dumps({"checksum": f"{run * 8}0123"}))
        names.append(policy_dir_name(mcfg, tcfg, str(step)))
    assert names[0] != names[1] and names[0] == f"{mcfg.hash()}-{tcfg.hash()}-repaaaaaaaa"
    shutil.copytree(tmp_path / "a", tmp_path / "moved" / "a")
    moved = tmp_path / "moved" / "a" / "checkpoints" / "step_00000010"
    assert policy_dir_name(mcfg, tcfg, str(moved)) == names[0]
    (tmp_path / "c" / "checkpoints" / "step_00000010").mkdir(parents=True)
    (tmp_path / "c" / "checkpoints" / "step_00000010" / "config.json").write_text("{}")
    with pytest.raises(ValueError, match="no checksum"):
        policy_dir_name(mcfg, tcfg, str(tmp_path / "c" / "checkpoints" / "step_00000010"))
    parent = tmp_path / "policies"
    assert policy_dir(parent, mcfg, tcfg, str(moved)) == parent / names[0]
    from dlp3d.core.io import sha256_bytes

    legacy = parent / f"{mcfg.hash()}-{tcfg.hash()}-rep{sha256_bytes(str(moved.resolve()).encode())[:8]}"
    legacy.mkdir(parents=True)
    assert policy_dir(parent, mcfg, tcfg, str(moved)) == legacy
    (parent / names[0]).mkdir()
    assert policy_dir(parent, mcfg, tcfg, str(moved)) == parent / names[0]


def test_a_policy_result_of_another_config_or_representation_is_stale():
    from dlp3d.eval.protocols.policy import get_suite_preset, policy_result_drift
    from dlp3d.policy.ec_diffuser import get_policy_preset

    _, train = get_policy_preset("cpu", "stack")
    sp = get_suite_preset("cpu")
    rec = {
        "method": "3d-dlp",
        "config": {"train": {**train.to_dict(), "log_every": 3}, "suite_preset": sp.to_dict(), "policy": {}},
        "extra": {"representation_checkpoint": "runs/a/step_00001000"},
    }
    assert policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, None) == []
    assert policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, "runs/a/step_00001000") == []
    assert policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, "runs/b") == [
        "representation runs/a/step_00001000"
    ]
    old = {**rec, "config": {**rec["config"], "train": {**train.to_dict(), "lr": 3e-4}}}
    assert policy_result_drift(old, "cpu", "stack", "3d-dlp", sp, None) == ["train.lr=0.0003"]
    small = sp.replace(n_rollouts=1)  # a custom suite preset (tests) compares with itself
    mine = {**rec, "config": {**rec["config"], "suite_preset": small.to_dict()}}
    assert policy_result_drift(mine, "cpu", "stack", "3d-dlp", small, None) == []
    assert policy_result_drift(mine, "cpu", "stack", "3d-dlp", sp, None) == ["suite_preset.n_rollouts=1"]
    # a representation trained in the run with its own --set fields: stale for another run, labelled
    warm = ["model.transparency_warmup=200", "model.transparency_warmup_kl=false"]
    rep = {**rec, "config": {**rec["config"], "representation": {"overrides": warm}}}
    assert policy_result_drift(rep, "cpu", "stack", "3d-dlp", sp, None, rep_overrides=warm) == []
    assert policy_result_drift(rep, "cpu", "stack", "3d-dlp", sp, None) == [
        f"representation.{o}" for o in warm
    ]
    assert policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, None, rep_overrides=warm) == [
        "representation.overrides=none"
    ]


def test_a_policy_result_on_a_name_now_holding_other_weights_is_stale(monkeypatch):
    """`pretrained:3d-dlp-vc/mimicgen` re-packed with newer weights: the same name, another identity."""
    import dlp3d.eval.protocols.policy as pp
    from dlp3d.policy.ec_diffuser import get_policy_preset

    _, train = get_policy_preset("cpu", "stack")
    sp = pp.get_suite_preset("cpu")
    name = "pretrained:3d-dlp-vc/mimicgen"
    rec = {
        "method": "3d-dlp",
        "config": {"train": train.to_dict(), "suite_preset": sp.to_dict(), "policy": {}},
        "extra": {"representation_checkpoint": name, "representation_identity": "6abc011f" + "0" * 56},
    }
    monkeypatch.setattr(pp, "representation_identity", lambda ckpt: "6abc011f" + "0" * 56)
    assert pp.policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, name) == []
    monkeypatch.setattr(pp, "representation_identity", lambda ckpt: "9d00e2b4" + "0" * 56)
    assert pp.policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, name) == [
        f"representation {name} with other weights (6abc011f, now 9d00e2b4)"
    ]
    older = {**rec, "extra": {"representation_checkpoint": name}}  # recorded no identity: by name only
    assert pp.policy_result_drift(older, "cpu", "stack", "3d-dlp", sp, name) == []


@pytest.mark.slow
def test_policy_protocol_end_to_end_smoke_resumes_and_supersedes(tmp_path):
    """Demos → frames → 3D-DLP-VC → tokens → EC-Diffuser → live rollouts (smoke sizes, ~40 s); a rerun
    finds every seed done, also when the representation it used is given explicitly (policy_result_drift is
    unit-tested above for the stale cases)."""
    pytest.importorskip("robosuite")
    import json

    from dlp3d.eval.results import iter_results, read_result

    kw = dict(out=tmp_path / "out", data_root=tmp_path / "data", progress=False)
    assert run_policy_protocol("mimicgen12", ["stack"], ["3d-dlp"], "smoke", **kw) == 0
    files = sorted(p for p, _ in iter_results(tmp_path / "out" / "results"))
    assert len(files) == 3
    rec = read_result(files[0])
    assert rec["protocol"] == "policy" and rec["extra"]["scripted_help"] is False
    assert {"success_rate_pct", "episode_steps", "stage_reach_grasp", "stage_lift_align"} <= set(
        rec["per_sample"]
    )
    assert rec["train_git_revision"] == rec["git_revision"]  # trained and evaluated by this process
    assert rec["extra"]["workspace"]["crop"] is None  # smoke: the task's box
    assert rec["probe"]["workspace"] == rec["extra"]["workspace"] and rec["probe"]["n_heldout_demos"] == 1
    # the row's cost: the representation's training and the token encoding as recorded, and their sum with
    # the policy's optimisation and the rollouts
    wt = rec["wall_time_s"]
    assert wt["representation_train"] > 0 and wt["tokens_encode"] > 0 and wt["train_cumulative"] > 0
    parts = wt["representation_train"] + wt["tokens_encode"] + wt["train_cumulative"] + wt["eval"]
    assert wt["row"] == pytest.approx(parts)
    before = {p: p.read_bytes() for p in files}
    assert run_policy_protocol("mimicgen12", ["stack"], ["3d-dlp"], "smoke", **kw) == 0
    assert {p: p.read_bytes() for p in files} == before  # all seeds done: nothing rerun
    # the same policy through --representation of the checkpoint it used: still done
    rep = rec["extra"]["representation_checkpoint"]
    assert (
        run_policy_protocol(
            "mimicgen12", ["stack"], ["3d-dlp"], "smoke", representation={"3d-dlp": rep}, **kw
        )
        == 0
    )
    assert {p: p.read_bytes() for p in files} == before
    assert json.loads(files[0].read_text())["extra"]["representation_checkpoint"] == rep


def test_policy_overrides_reach_the_configs_the_folder_key_and_the_stale_check(tmp_path):
    from dlp3d.eval.protocols.labels import policy_label_fields
    from dlp3d.eval.protocols.policy import (
        policy_configs,
        policy_result_drift,
        split_overrides,
        state_policy_dir,
        suite_preset_with,
    )

    sets = ["policy.train.steps=7", "policy.model.n_layers=2", "suite.n_rollouts=7", "train.steps=50"]
    assert split_overrides(sets) == {
        "representation": ["train.steps=50"],
        "model": ["n_layers=2"],
        "train": ["steps=7"],
        "suite": ["n_rollouts=7"],
    }
    m0, t0 = policy_configs("oracle", "cpu", "stack")
    m1, t1 = policy_configs("oracle", "cpu", "stack", sets)
    assert (t1.steps, m1.n_layers, t1.lr) == (7, 2, t0.lr)
    sp = suite_preset_with("cpu", sets)
    assert sp.n_rollouts == 7 and sp.n_demos == get_suite_preset("cpu").n_demos
    demos = tmp_path / "demos.hdf5"
    demos.write_bytes(b"not really hdf5, only fingerprinted")
    k0 = state_policy_dir(tmp_path, m0, t0, demos, 20)
    assert (
        state_policy_dir(tmp_path, m1, t1, demos, 20) != k0 != state_policy_dir(tmp_path, m0, t0, demos, 30)
    )
    with pytest.raises(ConfigError, match="policy.model"):
        split_overrides(["policy.steps=3"])
    with pytest.raises(ConfigError, match="unknown field"):
        policy_configs("oracle", "cpu", "stack", ["policy.train.nope=1"])
    # a result made with the overrides is this run's; without them it is stale; the leaderboard names them
    rec = {
        "method": "oracle",
        "protocol": "policy",
        "preset": "cpu",
        "dataset": "stack",
        "config": {"train": t1.to_dict(), "suite_preset": sp.to_dict(), "policy": m1.to_dict()},
        "extra": {"representation_checkpoint": None},
    }
    assert policy_result_drift(rec, "cpu", "stack", "oracle", sp, None, m1, t1) == []
    base = get_suite_preset("cpu")
    assert policy_result_drift(rec, "cpu", "stack", "oracle", base, None, m0, t0) == [
        "policy.n_layers=2",
        "suite_preset.n_rollouts=7",
        "train.steps=7",
    ]
    labels = policy_label_fields(rec["config"], method="oracle", preset="cpu", task="stack")
    assert labels["preset_drift"] == [
        "policy.n_layers=2",
        "suite_preset.n_rollouts=7",
        "train.steps=7",
    ]


@pytest.mark.slow
def test_oracle_end_to_end_smoke_with_heldout_fit(tmp_path):
    """Demos -> state tokens (no frames, no representation) -> EC-Diffuser -> live rollouts without cameras;
    the held-out action fit and the overrides are in the result files."""
    pytest.importorskip("robosuite")
    from dlp3d.eval.results import iter_results, read_result

    sets = ["policy.train.heldout_demos=1", "policy.train.lr_schedule=cosine", "policy.train.warmup_steps=5"]
    kw = dict(out=tmp_path / "out", data_root=tmp_path / "data", progress=False, overrides=sets)
    assert run_policy_protocol("mimicgen12", ["stack"], ["oracle"], "smoke", **kw) == 0
    task_data = preset_data_root(tmp_path / "data", "smoke") / "mimicgen" / "stack"
    assert (task_data / "demos.hdf5").is_file() and not (task_data / "frames").exists()
    files = sorted(p for p, _ in iter_results(tmp_path / "out" / "results"))
    rec = read_result(files[0])
    assert rec["method"] == "oracle" and "not in the paper" in rec["paper_method"]
    assert rec["overrides"] == sets and rec["config"]["train"]["lr_schedule"] == "cosine"
    fit = rec["extra"]["action_fit_heldout"]
    assert fit["n_windows"] > 0 and [h["step"] for h in rec["extra"]["action_fit_heldout_history"]] == [
        15,
        30,
    ]
    probe = rec["probe"]  # the oracle's tokens are the poses: the probe is exact on them
    assert max(probe["nearest_particle_m"]["mean"]) < 1e-6 and probe["n_heldout_demos"] == 1
    assert probe["threshold_m"] == 0.0  # smoke: recorded, not a gate
    assert (tmp_path / "out" / "probes" / "smoke" / "stack" / "oracle.json").exists()
    before = {p: p.read_bytes() for p in files}
    assert run_policy_protocol("mimicgen12", ["stack"], ["oracle"], "smoke", **kw) == 0
    assert {p: p.read_bytes() for p in files} == before  # same overrides: every seed done


@pytest.mark.slow
def test_record_on_done_seeds_records_new_rollouts_without_retraining(tmp_path):
    """--record after every seed is done: the finished policy is loaded (no training step), every seed's
    episodes rerun and recorded; the result files are untouched and the rerun matches them."""
    pytest.importorskip("robosuite")
    pytest.importorskip("rerun")
    import json

    from dlp3d.eval.results import iter_results

    kw = dict(out=tmp_path / "out", data_root=tmp_path / "data", progress=False)
    assert run_policy_protocol("mimicgen12", ["stack"], ["oracle"], "smoke", **kw) == 0
    files = sorted(p for p, _ in iter_results(tmp_path / "out" / "results"))
    before = {p: p.read_bytes() for p in files}
    ckpts = sorted((tmp_path / "out" / "checkpoints").rglob("step_*"))
    assert run_policy_protocol("mimicgen12", ["stack"], ["oracle"], "smoke", record=True, **kw) == 0
    assert {p: p.read_bytes() for p in files} == before
    assert sorted((tmp_path / "out" / "checkpoints").rglob("step_*")) == ckpts  # nothing trained
    rec_dir = tmp_path / "out" / "recordings" / "policy" / "smoke" / "stack"
    assert (rec_dir / "oracle.rrd").stat().st_size > 0
    summary = json.loads((rec_dir / "oracle.json").read_text())
    assert sorted(summary["seeds"]) == ["123", "42", "456"]
    assert all(v["matches_result_file"] for v in summary["seeds"].values())
    # 16 smoke steps never stack: a failure strip of the 64-pixel agentview at each of the episode's plans
    # (at most 6), no success strip
    import math

    from PIL import Image

    from dlp3d.policy.ec_diffuser import get_policy_preset

    assert [p.split("/")[-1] for p in summary["strips"]] == ["strip_failure_seed42_ep0.png"]
    plans = math.ceil(16 / get_policy_preset("smoke", "stack")[0].n_exe_steps)
    assert Image.open(summary["strips"][0]).size == (64 * min(6, plans), 64)
    # --record outcomes reruns only the first successful and the first failed episode (no success here:
    # seed 42's episode 0, the first failure)
    assert run_policy_protocol("mimicgen12", ["stack"], ["oracle"], "smoke", record="outcomes", **kw) == 0
    assert {p: p.read_bytes() for p in files} == before
    summary = json.loads((rec_dir / "oracle.json").read_text())
    assert summary["seeds"] == {
        "42": {"episodes": [0], "success": [False], "steps": [16], "matches_result_file": True}
    }
    assert [p.split("/")[-1] for p in summary["strips"]] == ["strip_failure_seed42_ep0.png"]
    with pytest.raises(ConfigError, match="record"):
        run_policy_protocol("mimicgen12", ["stack"], ["oracle"], "smoke", record="some", **kw)


def test_outcome_episodes_pick_the_first_success_and_the_first_failure():
    from dlp3d.eval.protocols.policy import _outcome_episodes

    assert _outcome_episodes({42: [False, False], 123: [False, True, True]}) == {42: [0], 123: [1]}
    assert _outcome_episodes({42: [True, False, True]}) == {42: [0, 1]}
    assert _outcome_episodes({42: [True], 123: [True]}) == {42: [0]}
    assert _outcome_episodes({42: []}) == {}


@pytest.mark.slow
def test_a_probe_above_the_threshold_refuses_the_rollouts(tmp_path, capsys):
    """With a threshold no read-out can meet, nothing is trained and no rollout runs; the message names the
    measured error, the threshold and the override."""
    pytest.importorskip("robosuite")
    sets = ["suite.probe_max_error=1e-9"]
    kw = dict(out=tmp_path / "out", data_root=tmp_path / "data", progress=False, overrides=sets)
    assert run_policy_protocol("mimicgen12", ["stack"], ["oracle"], "smoke", **kw) == 1
    out = capsys.readouterr().out
    assert "stack/oracle: REFUSED" in out and "above the 1e-09 m threshold" in out
    assert "--set suite.probe_max_error=" in out
    assert not (tmp_path / "out" / "results").exists()
    assert not (tmp_path / "out" / "checkpoints").exists()  # no policy trained
    rep = __import__("json").loads(
        (tmp_path / "out" / "probes" / "smoke" / "stack" / "oracle.json").read_text()
    )
    assert f"{rep['max_position_rmse_m']:.4f} m RMSE" in out


def test_one_workspace_box_per_representation():
    """cpu: a 3d-dlp representation trained here uses the reconstruction protocol's tight crop (its run
    config records it); smoke / paper, other tasks and the other methods keep the task's box and their
    run configs (and folder hashes) as before; a result without a recorded box used the task's."""
    from pathlib import Path

    from dlp3d.eval.protocols.policy import (
        policy_result_drift,
        policy_workspace,
        representation_run_config,
    )
    from dlp3d.policy.frames.refuse import crop_box

    ws = policy_workspace("3d-dlp", "stack", "cpu")
    assert ws.crop == "tight" and ws.same_box(*crop_box("stack", "tight"))
    assert policy_workspace("3d-dlp", "stack", "smoke").crop is None
    assert policy_workspace("3d-dlp", "stack", "paper").crop is None
    assert policy_workspace("3d-dlp", "square", "cpu").crop is None  # no tight box for it
    assert policy_workspace("3d-dlp", "stack", "cpu", overrides=["data.options.crop=tight"]).crop == "tight"
    for m in ("2d-dlp", "2d-dlp-mv", "oracle", "equidiff"):
        assert policy_workspace(m, "stack", "cpu") is None
    sp = get_suite_preset("cpu")
    args = ("3d-dlp", "stack", "cpu", sp, Path("/f"), Path("/d"), [])
    full, tight = representation_run_config(*args), representation_run_config(*args, crop="tight")
    assert "crop" not in full.data.options and tight.data.options["crop"] == "tight"
    assert full.hash() != tight.hash()
    from dlp3d.policy.ec_diffuser import get_policy_preset

    _, train = get_policy_preset("cpu", "stack")
    cfg = {"train": train.to_dict(), "suite_preset": sp.to_dict(), "policy": {}}
    rec = {"method": "3d-dlp", "config": cfg, "extra": {}}
    assert policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, None, workspace=ws) == [
        "workspace [-0.3, -0.3, 0.79] .. [0.3, 0.3, 1.39]"
    ]
    task_box = policy_workspace("3d-dlp", "stack", "smoke")
    assert policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, None, workspace=task_box) == []
    rec["extra"]["workspace"] = ws.to_dict()
    assert policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, None, workspace=ws) == []
    # the probe's gate decides whether rollouts run, not what they measure: not a drift
    rec["config"]["suite_preset"] = sp.replace(probe_max_error=0.05).to_dict()
    assert policy_result_drift(rec, "cpu", "stack", "3d-dlp", sp, None, workspace=ws) == []


def test_a_constant_background_stream_gets_no_token():
    import torch

    from dlp3d.eval.protocols.policy import _token_widths

    def ep(bg):
        t = bg.shape[0]
        return {
            "particles": torch.zeros(t, 3, 12),
            "bg": bg,
            "action": torch.zeros(t, 7),
            "proprio": torch.zeros(t, 10),
        }

    const = [ep(torch.full((5, 4), 0.3)), ep(torch.full((4, 4), 0.3))]
    assert _token_widths(const) == {"particle_dim": 12, "bg_dim": 0, "action_dim": 7, "proprio_dim": 10}
    # one frame of one episode differs: the stream carries something and keeps its token
    varied = [const[0], ep(torch.full((4, 4), 0.3))]
    varied[1]["bg"][2, 1] = 0.31
    assert _token_widths(varied)["bg_dim"] == 4


def test_wall_times_sum_the_row_only_when_every_part_is_known():
    from dlp3d.eval.protocols.policy import _wall_times

    full = _wall_times(10.0, 2.0, 30.0, {"representation_train": 100.0, "tokens_encode": 5.0})
    assert full == {
        "train": 10.0,
        "eval": 2.0,
        "total": 12.0,
        "train_cumulative": 30.0,
        "representation_train": 100.0,
        "tokens_encode": 5.0,
        "row": 137.0,
    }
    # a token cache written before the encode time was recorded: no row total
    assert "row" not in _wall_times(10.0, 2.0, 30.0, {"representation_train": 100.0})
    assert _wall_times(0.0, 2.0, None, {}) == {"train": 0.0, "eval": 2.0, "total": 2.0}


def test_help_states_each_suite_preset_as_the_preset_defines_it():
    """The presets line of ``dlp3d-eval policy --help`` is built from the presets (it once said 20 demos and
    5 rollouts for cpu long after the preset moved to 200 demos and 10 rollouts)."""
    from dlp3d.eval.commands.policy import DESCRIPTION

    for name in ("smoke", "cpu", "paper"):
        p = get_suite_preset(name)
        line = next(ln for ln in DESCRIPTION.splitlines() if ln.strip().startswith(name + " "))
        assert f"{p.n_demos} demos" in line and f"{p.n_rollouts} rollouts/seed" in line, line
        assert f"{p.resolution}^3" in line and f"{p.max_steps} steps max" in line, line
        assert ("DART noise" in line) == bool(p.demo_noise), line


def test_the_policy_command_module_states_its_presets_without_importing_torch():
    """``dlp3d-eval --help`` builds every command's description; the presets line must not pull in torch
    (0.5 s against 2.3 s for the whole CLI's help)."""
    import subprocess
    import sys

    code = (
        "import sys, dlp3d.eval.commands.policy as p; "
        "assert 'cpu ' in p.DESCRIPTION; print('torch' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip() == "False"
