"""Result-file schema and leaderboard regeneration (byte-identical, values aggregated over seeds)."""

import json

import pytest

from dlp3d.core.io import CorruptFileError
from dlp3d.eval.leaderboard import build_leaderboard
from dlp3d.eval.results import make_result, read_result, result_path, write_result


def _write(
    root, seed, psnr_values, iou_values, method="3d-dlp-vc", paper_method="3D-DLP-VC", preset="cpu", **fields
):
    rec = make_result(
        protocol="recon",
        table="recon_rgb_voxels",
        dataset="generic-shapes-rgb",
        paper_dataset="GenericShapes",
        method=method,
        paper_method=paper_method,
        setting="",
        seed=seed,
        preset=preset,
        per_sample={"masked_psnr": psnr_values, "iou": iou_values},
        higher_is_better={},
        config={"a": 1},
        config_hash="abc",
        wall_time_s={"total": 1.0},
        **fields,
    )
    rec["date"] = "2026-12-14"
    rec["git_revision"] = "0123456789abcdef"
    p = result_path(root, "recon", rec["dataset"], method, "", seed, preset)
    if fields.get("overrides"):
        p = p.with_name(f"overrides_{p.name}")
    write_result(p, rec)
    return p


def test_result_roundtrip_nan_and_checksum(tmp_path):
    p = _write(tmp_path, 0, [10.0, float("nan"), 12.0], [0.5, 0.5, 0.5])
    rec = read_result(p)
    assert rec["per_sample"]["masked_psnr"] == [10.0, None, 12.0]
    assert rec["metrics"]["masked_psnr"] == {"mean": 11.0, "std": 1.0, "n": 3, "n_nan": 1}
    data = json.loads(p.read_text())
    data["metrics"]["iou"]["mean"] = 0.99  # a hand-edited number is detected
    p.write_text(json.dumps(data))
    with pytest.raises(CorruptFileError, match="checksum"):
        read_result(p)


def test_leaderboard_values_and_byte_identical(tmp_path):
    res = tmp_path / "runs"
    # seed means 10, 12, 14 -> mean 12.00, std (ddof=1) 2.00; IoU 0.2, 0.3, 0.4 -> 0.300 ± 0.100
    for seed, (ps, io) in enumerate([(10.0, 0.2), (12.0, 0.3), (14.0, 0.4)]):
        _write(res, seed, [ps - 1, ps + 1], [io, io])
    _write(res, 0, [9.0], [0.1], method="ae", paper_method="AE", preset="smoke")
    out1, out2 = tmp_path / "lb1", tmp_path / "lb2"
    build_leaderboard(res, out1)
    build_leaderboard(res, out2)
    files1 = sorted(p.name for p in out1.iterdir())
    assert files1 == sorted(p.name for p in out2.iterdir())
    assert "recon_rgb_voxels.md" in files1 and "policy_mimicgen12.csv" in files1 and "README.md" in files1
    for name in files1:
        assert (out1 / name).read_bytes() == (out2 / name).read_bytes(), name
    md = (out1 / "recon_rgb_voxels.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| GenericShapes | 3D-DLP-VC |"))
    assert "12.00 ± 2.00" in row and "0.300 ± 0.100" in row and "10.68 ± 0.86" in row  # ours and paper
    assert "generic-shapes-rgb / cpu" in row and "| 3 |" in row and "2026-12-14" in row
    ae = next(line for line in md.splitlines() if line.startswith("| GenericShapes | AE |"))
    assert "9.00 ± 0.00" in ae and "9.64 ± 0.5" in ae
    # paper rows we did not run stay listed with — for ours
    assert any(line.startswith("| MimicGen | VAE |") and "| — |" in line for line in md.splitlines())
    csv = (out1 / "recon_rgb_voxels.csv").read_text().splitlines()
    assert csv[0].startswith("table,paper_dataset")
    # adding a result changes the table; removing it restores the original bytes
    extra = _write(res, 3, [20.0], [0.9])
    build_leaderboard(res, out2)
    assert (out2 / "recon_rgb_voxels.md").read_bytes() != (out1 / "recon_rgb_voxels.md").read_bytes()
    extra.unlink()
    build_leaderboard(res, out2)
    assert (out2 / "recon_rgb_voxels.md").read_bytes() == (out1 / "recon_rgb_voxels.md").read_bytes()


def test_leaderboard_cli_and_corrupt(tmp_path):
    from dlp3d.eval.cli import main

    p = _write(tmp_path / "r", 0, [10.0], [0.5])
    cmd = ["leaderboard", "--results", str(tmp_path / "r"), "--out", str(tmp_path / "lb"), "--no-plots"]
    assert main(cmd) == 0  # (the plots: test_leaderboard_plots.py)
    p.write_text(p.read_text()[:50])
    assert main(cmd) == 1
    assert main([*cmd, "--skip-corrupt"]) == 0


def test_git_column_names_the_training_revision(tmp_path):
    # a re-evaluated result: evaluated at 0123456789, trained at fedcba9876 -> the table names the trainer
    _write(tmp_path / "runs", 0, [10.0], [0.2], train_git_revision="fedcba9876543210")
    _write(tmp_path / "runs", 1, [12.0], [0.4])  # no training revision recorded: the evaluating one
    build_leaderboard(tmp_path / "runs", tmp_path / "lb")
    md = (tmp_path / "lb" / "recon_rgb_voxels.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| GenericShapes | 3D-DLP-VC |"))
    assert row.rstrip().endswith("| 0123456789 fedcba9876 |"), row


def test_results_with_overrides_are_their_own_row(tmp_path):
    """A run with config overrides is never averaged with plain preset runs; its row names the overrides."""
    res = tmp_path / "runs"
    _write(res, 0, [10.0], [0.2])
    _write(res, 0, [20.0], [0.6], overrides=["model.beta_rec=0.5"])
    build_leaderboard(res, tmp_path / "lb")
    md = (tmp_path / "lb" / "recon_rgb_voxels.md").read_text().splitlines()
    rows = [line for line in md if line.startswith("| GenericShapes | 3D-DLP-VC |")]
    assert len(rows) == 2
    plain = next(r for r in rows if "generic-shapes-rgb / cpu |" in r)
    over = next(r for r in rows if "generic-shapes-rgb / cpu + model.beta_rec=0.5 |" in r)
    assert "10.00 ± 0.00" in plain and "20.00 ± 0.00" in over


def test_results_on_differently_generated_data_are_their_own_rows(tmp_path):
    """Seeds on the same data average; a run on regenerated data (another manifest checksum) is a separate
    row, and only then do the rows show the checksum."""
    res = tmp_path / "runs"
    _write(res, 0, [10.0], [0.2], data_checksum="aaaa1111" * 8)
    _write(res, 1, [12.0], [0.2], data_checksum="aaaa1111" * 8)
    build_leaderboard(res, tmp_path / "lb")
    md = (tmp_path / "lb" / "recon_rgb_voxels.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| GenericShapes | 3D-DLP-VC |"))
    assert "11.00 ± 1.41" in row and "generic-shapes-rgb / cpu |" in row
    _write(res, 2, [30.0], [0.2], data_checksum="bbbb2222" * 8)
    build_leaderboard(res, tmp_path / "lb")
    md = (tmp_path / "lb" / "recon_rgb_voxels.md").read_text().splitlines()
    rows = [line for line in md if line.startswith("| GenericShapes | 3D-DLP-VC |")]
    assert len(rows) == 2
    assert any("generic-shapes-rgb @aaaa1111 / cpu" in r and "11.00 ± 1.41" in r for r in rows)
    assert any("generic-shapes-rgb @bbbb2222 / cpu" in r and "30.00 ± 0.00" in r for r in rows)


def test_a_run_of_an_older_preset_is_labelled_with_what_it_trained_with():
    """The protocol records how a run's config differs from its preset (seed and runtime settings such as
    threads and the data root don't count) and a key of what it computed; the label is made of that."""
    from dlp3d.core.presets import get_run_config
    from dlp3d.eval.leaderboard.build import preset_label
    from dlp3d.eval.protocols.labels import label_fields, record_label_fields

    cur = get_run_config("3d-dlp-vc", "generic-shapes-rgb", "cpu")
    kw = dict(protocol="recon", dataset="generic-shapes-rgb", preset="cpu")
    same = get_run_config(
        "3d-dlp-vc", "generic-shapes-rgb", "cpu", ["train.seed=3", "train.threads=1", "data.root=/elsewhere"]
    )
    plain = label_fields(same.to_dict(), **kw)
    assert plain["preset_drift"] == [] and plain == label_fields(cur.to_dict(), **kw)
    assert preset_label({"preset": "cpu", "overrides": ["train.seed=3"], **plain}) == "cpu"
    old = get_run_config("3d-dlp-vc", "generic-shapes-rgb", "cpu", [f"train.steps={cur.train.steps + 500}"])
    longer = label_fields(old.to_dict(), **kw)
    assert longer["preset_drift"] == [f"train.steps={cur.train.steps + 500}"]
    assert longer["config_key"] != plain["config_key"]
    assert preset_label({"preset": "cpu", **longer}) == f"cpu + train.steps={cur.train.steps + 500}"
    # no preset to compare against (a foreign config): nothing to record, the recorded overrides label it
    rec = {"protocol": "recon", "preset": "cpu", "dataset": "generic-shapes-rgb"}
    rec["overrides"] = ["train.seed=3"]
    assert record_label_fields({**rec, "config": {"a": 1}}) == {}
    assert preset_label(rec) == "cpu + train.seed=3"


def test_a_field_at_its_compat_value_does_not_change_the_config_key():
    """A field added later is missing from older configs: at its ``compat`` value it keys the same, so runs
    before and after the field existed stay one row."""
    from dlp3d.core.config import compat_values
    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train.config import RESULT_INVARIANT_FIELDS
    from dlp3d.eval.protocols.labels import config_key

    cfg = get_run_config("3d-dlp-vc", "mimicgen", "cpu")
    compat = compat_values(cfg)
    d = cfg.to_dict()
    field, value = next((k, v) for k, v in compat.items() if k.startswith("model."))
    leaf = field.split(".", 1)[1]
    d["model"][leaf] = value
    older = {**d, "model": {k: v for k, v in d["model"].items() if k != leaf}}
    ignore = RESULT_INVARIANT_FIELDS
    assert config_key(d, compat, ignore) == config_key(older, compat, ignore)
    assert config_key(d, {}, ignore) != config_key(older, {}, ignore)


def test_a_resizable_rgbd_result_is_compared_with_the_protocols_job_config():
    """mimicgen-rgbd jobs carry the protocol's image-size override: that is the preset, not drift; another
    size still is."""
    from dlp3d.core.presets import get_run_config
    from dlp3d.eval.protocols.labels import label_fields

    kw = dict(protocol="recon", dataset="mimicgen-rgbd", preset="cpu")
    job = get_run_config("3d-dlp-d", "mimicgen-rgbd", "cpu", ["data.options.image_size=64"])
    assert label_fields(job.to_dict(), **kw)["preset_drift"] == []
    big = get_run_config(
        "3d-dlp-d", "mimicgen-rgbd", "cpu", ["data.options.image_size=128", "model.image_size=128"]
    )
    drift = label_fields(big.to_dict(), **kw)["preset_drift"]
    assert drift and all("128" in d for d in drift)


def test_a_policy_result_of_an_older_policy_preset_is_labelled():
    """Policy results compare the policy's training config and the suite preset with the preset's; the
    checkpoint cadence does not count (neither in the drift nor in the key)."""
    from dlp3d.eval.protocols.labels import policy_label_fields
    from dlp3d.eval.protocols.policy import get_suite_preset
    from dlp3d.policy.ec_diffuser import get_policy_preset

    _, train = get_policy_preset("cpu", "stack")
    suite = get_suite_preset("cpu").to_dict()
    kw = dict(method="3d-dlp", preset="cpu", task="stack")
    now = {"train": {**train.to_dict(), "ckpt_every": 7}, "suite_preset": suite, "policy": {}}
    plain = policy_label_fields(now, **kw)
    assert plain["preset_drift"] == []
    assert plain == policy_label_fields({**now, "train": train.to_dict()}, **kw)
    old = {**now, "train": {**train.to_dict(), "steps": train.steps // 2}}
    assert policy_label_fields(old, **kw)["preset_drift"] == [f"train.steps={train.steps // 2}"]
    fewer = {**now, "suite_preset": {**suite, "n_demos": 3}}
    assert policy_label_fields(fewer, **kw)["preset_drift"] == ["suite_preset.n_demos=3"]
    # a representation trained with its own --set fields is its own row, and its label says so
    warm = {**now, "representation": {"overrides": ["model.transparency_warmup=200"]}}
    labels = policy_label_fields(warm, **kw)
    assert labels["preset_drift"] == ["representation.model.transparency_warmup=200"]
    assert labels["config_key"] != plain["config_key"]


def test_labels_and_groups_come_from_the_result_files(tmp_path):
    """The recorded drift labels a row; without one the recorded overrides do; one label with two config
    keys (a preset that changed between the runs) is two rows, each marked with its key."""
    res = tmp_path / "runs"
    _write(res, 0, [10.0], [0.2], preset_drift=["model.beta_rec=0.5"], config_key="k1", overrides=["x=1"])
    _write(res, 1, [11.0], [0.2], preset_drift=["model.beta_rec=0.5"], config_key="k1", overrides=["x=1"])
    _write(res, 0, [20.0], [0.2], method="ae", paper_method="AE", overrides=["model.z=2"])
    build_leaderboard(res, tmp_path / "lb")
    md = (tmp_path / "lb" / "recon_rgb_voxels.md").read_text().splitlines()
    dlp = next(line for line in md if line.startswith("| GenericShapes | 3D-DLP-VC |"))
    assert "generic-shapes-rgb / cpu + model.beta_rec=0.5 | 2 |" in dlp and "@k1" not in dlp
    ae = next(line for line in md if line.startswith("| GenericShapes | AE |"))
    assert "generic-shapes-rgb / cpu + model.z=2 |" in ae
    # a third seed under the same label, but another config: not averaged in
    _write(res, 2, [30.0], [0.2], preset_drift=["model.beta_rec=0.5"], config_key="k2", overrides=["x=1"])
    build_leaderboard(res, tmp_path / "lb")
    md = (tmp_path / "lb" / "recon_rgb_voxels.md").read_text().splitlines()
    rows = [line for line in md if line.startswith("| GenericShapes | 3D-DLP-VC |")]
    assert len(rows) == 2
    assert any("cpu + model.beta_rec=0.5 @k1 | 2 |" in r and "10.50 ± 0.71" in r for r in rows)
    assert any("cpu + model.beta_rec=0.5 @k2 | 1 |" in r and "30.00 ± 0.00" in r for r in rows)


_BLOCKED = (
    "dlp3d.eval.protocols",
    "dlp3d.core.presets",
    "dlp3d.core.models",
    "dlp3d.core.data",
    "dlp3d.policy",
    "dlp3d.baselines",
)


@pytest.mark.slow
def test_the_committed_tables_are_rebuilt_from_the_result_files_alone(tmp_path):
    """With the protocols, the presets, the models, the dataset registry and the policy and baseline
    packages unimportable, the leaderboard module imports and rebuilds every committed table (Markdown and
    CSV) byte for byte from the committed result files."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    code = (
        "import sys\n"
        f"for name in {_BLOCKED!r}:\n"
        "    sys.modules[name] = None\n"
        "from dlp3d.eval.leaderboard import build_leaderboard\n"
        "build_leaderboard(sys.argv[1], sys.argv[2])\n"
        "bad = sorted(m for m in sys.modules if m.startswith(" + repr(_BLOCKED) + ") and sys.modules[m])\n"
        "assert not bad, bad\n"
    )
    out = tmp_path / "lb"
    run = subprocess.run(
        [sys.executable, "-c", code, str(repo / "leaderboard" / "results"), str(out)],
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert run.returncode == 0, run.stderr[-2000:]
    tables = sorted(p for p in (repo / "leaderboard").iterdir() if p.suffix in (".md", ".csv"))
    tables = [p for p in tables if p.name != "README.md"]  # the committed index embeds the plots
    assert len(tables) >= 20
    for p in tables:
        assert (out / p.name).read_bytes() == p.read_bytes(), p.name


_PAPER_POLICY_NAMES = {"3d-dlp": "3D-DLP", "2d-dlp": "2D-DLP single-view"}


def _write_policy_record(root, seed, method="3d-dlp", *, per_sample, **fields):
    """One smoke-preset stack policy result under ``root`` (the shape ``dlp3d-eval policy`` writes)."""
    rec = make_result(
        protocol="policy",
        table="policy_mimicgen12",
        dataset="stack",
        paper_dataset="stack",
        method=method,
        paper_method=_PAPER_POLICY_NAMES[method],
        setting="",
        seed=seed,
        preset="smoke",
        per_sample=per_sample,
        higher_is_better={"episode_steps": False},
        config={},
        **fields,
    )
    write_result(result_path(root, "policy", "stack", method, "", seed, "smoke"), rec)


def test_policy_table_shows_stage_progress_columns(tmp_path):
    # two seeds of stack: success 0 %, reach+grasp stage maxima 0.3 / 0.5 (mean of seeds 0.400 ± 0.141)
    for seed, rg in ((42, [0.2, 0.4]), (123, [0.5, 0.5])):
        per_sample = {"success_rate_pct": [0.0, 0.0], "episode_steps": [500, 500], "stage_reach_grasp": rg}
        _write_policy_record(tmp_path / "runs", seed, per_sample=per_sample)
    build_leaderboard(tmp_path / "runs", tmp_path / "lb")
    md = (tmp_path / "lb" / "policy_mimicgen12.md").read_text()
    assert "| reach_grasp stage max ↑ (ours) |" in md
    row = next(line for line in md.splitlines() if line.startswith("| stack | 3D-DLP |"))
    assert "0.400 ± 0.141" in row and "0.0 ± 0.0" in row.replace("0.00", "0.0")


def test_policy_table_shows_the_token_probe_only_where_results_have_one(tmp_path):
    def rec(seed, method, probe):
        _write_policy_record(
            tmp_path / "runs",
            seed,
            method,
            per_sample={"success_rate_pct": [0.0], "episode_steps": [500]},
            **({"probe": {"max_position_rmse_m": probe}} if probe is not None else {}),
        )

    rec(42, "2d-dlp", None)
    build_leaderboard(tmp_path / "runs", tmp_path / "lb")
    before = (tmp_path / "lb" / "policy_mimicgen12.md").read_bytes()
    assert b"token probe" not in before  # no probe anywhere: the table as before
    rec(42, "3d-dlp", 0.011)
    rec(123, "3d-dlp", 0.013)
    build_leaderboard(tmp_path / "runs", tmp_path / "lb")
    md = (tmp_path / "lb" / "policy_mimicgen12.md").read_text()
    assert "| token probe position RMSE m ↓ (ours) |" in md
    row = next(line for line in md.splitlines() if line.startswith("| stack | 3D-DLP | stack / smoke"))
    assert "| 0.012 ± 0.001 |" in row  # mean ± std of the seeds' 0.011, 0.013
    row2 = next(line for line in md.splitlines() if line.startswith("| stack | 2D-DLP single-view | stack"))
    assert row2.count("—") >= 1


def test_policy_table_shows_the_heldout_action_fit_where_results_have_one(tmp_path):
    for seed, ratio in ((42, 0.50), (123, 0.54)):
        _write_policy_record(
            tmp_path / "runs",
            seed,
            per_sample={"success_rate_pct": [100.0], "episode_steps": [120]},
            extra={"action_fit_heldout": {"ratio": ratio, "action_l1": 0.3}},
        )
    build_leaderboard(tmp_path / "runs", tmp_path / "lb")
    md = (tmp_path / "lb" / "policy_mimicgen12.md").read_text()
    assert "| held-out action_fit ↓ (ours) |" in md
    row = next(line for line in md.splitlines() if line.startswith("| stack | 3D-DLP | stack / smoke"))
    assert "| 0.520 ± 0.028 |" in row  # mean ± std of 0.50 and 0.54


def test_policies_on_two_representations_are_two_rows(tmp_path):
    """One policy config on two representation checkpoints (a re-packed ``pretrained:`` name) is two rows,
    each labelled with its representation's identity; an older result that recorded no identity is
    told by its policy folder's ``-rep<checksum>`` suffix."""
    ok = {"success_rate_pct": [100.0], "episode_steps": [100]}
    bad = {"success_rate_pct": [0.0], "episode_steps": [500]}
    old_ckpt = "checkpoints/stack/policy-3d-dlp/aaaa-bbbb-rep6abc011f/checkpoints/step_00010000"
    for seed in (42, 123):
        _write_policy_record(tmp_path / "runs" / "old", seed, per_sample=bad, checkpoint=old_ckpt)
        _write_policy_record(
            tmp_path / "runs" / "new", seed, per_sample=ok, extra={"representation_identity": "750d7759" * 8}
        )
    build_leaderboard(tmp_path / "runs", tmp_path / "lb")
    rows = [
        line
        for line in (tmp_path / "lb" / "policy_mimicgen12.md").read_text().splitlines()
        if line.startswith("| stack | 3D-DLP |")
    ]
    assert len(rows) == 2
    assert any("stack @rep6abc011f / smoke | 2 | 0.0 ± 0.0" in r for r in rows)
    assert any("stack @rep750d7759 / smoke | 2 | 100.0 ± 0.0" in r for r in rows)
