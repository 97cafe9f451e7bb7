"""The reconstruction protocol end to end on the eval fixture: skips, result files, resume after a kill
(between jobs and mid-training: nothing duplicated or lost), and the submitit local executor."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import eval_fixture  # noqa: F401  (registers the fixture model and datasets)
import pytest

from dlp3d.eval.protocols.recon import plan_recon, run_protocol
from dlp3d.eval.protocols.runner import run_jobs
from dlp3d.eval.results import iter_results, read_result

HERE = Path(__file__).resolve().parent
M = "test-eval-blobnet"


def _plan(out, data, datasets, seeds=2, **kw):
    return plan_recon(
        datasets,
        [M],
        seeds,
        "smoke",
        str(out),
        data_root=str(data),
        progress=False,
        plugins=("eval_fixture",),
        **kw,
    )


@pytest.mark.slow
def test_recon_protocol_skips_results_and_rerun(tmp_path):
    out, data = tmp_path / "out", tmp_path / "data"
    plan = _plan(out, data, ["test-eval-blobs", "test-eval-external", "no-such-dataset"], seeds=2)
    skipped = {s.name: s.reason for s in plan.skipped}
    assert "unpack it into <data root>/test-eval-external/" in skipped["test-eval-external"]
    assert "unknown dataset" in skipped["no-such-dataset"]
    assert [n for n, _ in plan.generated] == ["test-eval-blobs"]  # generated because it was missing
    assert [j.label for j in plan.jobs] == [f"test-eval-blobs/{M}/seed0", f"test-eval-blobs/{M}/seed1"]
    assert run_protocol(plan, out=str(out)) == 0
    files = sorted(p for p, _ in iter_results(out / "results"))
    assert len(files) == 2
    rec = read_result(files[0])
    assert rec["num_samples"] == 3 and len(rec["per_sample"]["masked_psnr"]) == 3
    assert set(rec["metrics"]) == {"masked_psnr", "iou", "fg_ari", "object_recall"}
    assert rec["table"] == "recon_rgb_voxels" and rec["config"]["train"]["seed"] == 0
    assert rec["hardware"]["torch"] and rec["wall_time_s"]["total"] > 0 and rec["preset"] == "smoke"
    # what the leaderboard labels and groups by is recorded: no drift from the preset, one key for both seeds
    assert rec["preset_drift"] == [] and rec["config_key"] == read_result(files[1])["config_key"]
    ck_meta = json.loads((out / rec["checkpoint"] / "config.json").read_text())
    assert "train_git_revision" in rec and rec["train_git_revision"] == ck_meta["git_revision"]
    rrd = out / "recordings" / "recon" / "smoke" / "test-eval-blobs" / f"{M}.rrd"
    assert rrd.exists() and (rrd.parent / f"{M}_decomposition.png").exists()
    assert (rrd.parent / "comparison.png").exists()
    assert (out / "leaderboard" / "recon_rgb_voxels.md").exists()
    # unknown method skipped, not crashed on
    plan_m = plan_recon(["test-eval-blobs"], ["no-such-model"], 1, "smoke", str(out), data_root=str(data))
    assert "not in this checkout" in plan_m.skipped[0].reason and not plan_m.jobs
    # re-running does nothing new: same bytes
    before = {p: p.read_bytes() for p in files}
    plan2 = _plan(out, data, ["test-eval-blobs"], seeds=2)
    outcomes = run_jobs(plan2.jobs)
    assert [o.status for o in outcomes] == ["skipped", "skipped"]
    assert {p: p.read_bytes() for p in files} == before


@pytest.mark.slow
def test_resume_after_kill_between_and_mid_job(tmp_path):
    out, data = tmp_path / "out", tmp_path / "data"
    env = {**os.environ, "PYTHONPATH": f"{HERE}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    cmd = [
        sys.executable,
        "-m",
        "dlp3d.eval.cli",
        "recon",
        "--dataset",
        "test-eval-occ",
        "--methods",
        M,
        "--seeds",
        "2",
        "--preset",
        "smoke",
        "--out",
        str(out),
        "--data-root",
        str(data),
        "--plugin",
        "eval_fixture",
        "--no-progress",
        "--no-record",
        "--set",
        "model.step_delay=0.4",
    ]
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    seed0 = None
    try:
        deadline = time.time() + 50
        # wait for: seed 0's result file, then the first checkpoint of seed 1's training (mid-job)
        while time.time() < deadline and proc.poll() is None:
            res = sorted((out / "results").rglob("seed0.json")) if (out / "results").exists() else []
            ck = [p for p in (out / "checkpoints").rglob("step_*") if p.is_dir()] if res else []
            runs = {p.parent.parent for p in ck}
            if res and len(runs) >= 2:
                seed0 = res[0]
                break
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert seed0 is not None, "the protocol did not reach seed 1's first checkpoint in time"
    assert not list((out / "results").rglob("seed1.json"))  # killed mid-job: no partial result file
    seed0_bytes = seed0.read_bytes()
    plan = plan_recon(
        ["test-eval-occ"],
        [M],
        2,
        "smoke",
        str(out),
        data_root=str(data),
        progress=False,
        record=False,
        plugins=("eval_fixture",),
        overrides=("model.step_delay=0.4",),
    )
    outcomes = run_jobs(plan.jobs)
    assert [o.status for o in outcomes] == ["skipped", "done"]
    assert seed0.read_bytes() == seed0_bytes
    files = sorted((out / "results").rglob("*.json"))
    assert [p.name for p in files] == ["seed0.json", "seed1.json"]  # nothing duplicated or lost
    rec1 = read_result(files[1])
    assert rec1["extra"]["resumed_from"] is not None  # the interrupted training resumed from its checkpoint
    assert rec1["extra"]["train_steps"] == 4
    # the killed call's training (>= one 0.4 s step before its checkpoint) counts in the cumulative time
    wall = rec1["wall_time_s"]
    assert wall["train_cumulative"] > wall["train"] > 0


@pytest.mark.slow
def test_submitit_local_executor_same_results(tmp_path, monkeypatch):
    pytest.importorskip("submitit")
    monkeypatch.setenv("PYTHONPATH", f"{HERE}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    data = tmp_path / "data"
    plan_a = plan_recon(
        ["test-eval-occ"],
        [M],
        1,
        "smoke",
        str(tmp_path / "a"),
        data_root=str(data),
        progress=False,
        record=False,
        plugins=("eval_fixture",),
    )
    plan_b = plan_recon(
        ["test-eval-occ"],
        [M],
        1,
        "smoke",
        str(tmp_path / "b"),
        data_root=str(data),
        progress=False,
        record=False,
        plugins=("eval_fixture",),
    )
    local = run_jobs(plan_a.jobs, "local")
    sub = run_jobs(plan_b.jobs, "submitit", cluster="local", slurm={"timeout_min": 5})
    assert [o.status for o in sub] == ["done"], sub[0].message
    ra, rb = read_result(local[0].result_file), read_result(sub[0].result_file)
    assert Path(sub[0].result_file).relative_to(tmp_path / "b") == Path(local[0].result_file).relative_to(
        tmp_path / "a"
    )
    assert ra["per_sample"] == rb["per_sample"] and ra["config_hash"] == rb["config_hash"]
    assert list((tmp_path / "b" / "submitit").rglob("*_log.out"))  # it really ran as a submitit job


def test_protocol_options_object_equals_keywords_and_rejects_bad_input(tmp_path):
    from dlp3d.eval.protocols.ablate import plan_ablation
    from dlp3d.eval.protocols.recon import ProtocolOptions

    kw = dict(data_root=str(tmp_path), progress=False, plugins=["eval_fixture"], overrides=["train.steps=2"])
    opts = ProtocolOptions(**kw, seed_offset=4)
    by_kw = plan_recon(["test-eval-occ"], [M], 2, "smoke", str(tmp_path), seed_offset=4, **kw)
    by_opts = plan_recon(["test-eval-occ"], [M], 2, "smoke", str(tmp_path), opts)
    assert by_kw.jobs == by_opts.jobs and [j.seed for j in by_kw.jobs] == [4, 5]
    assert by_kw.jobs[0].overrides == ("train.steps=2",) and by_kw.jobs[0].plugins == ("eval_fixture",)
    assert [j.record for j in by_kw.jobs] == [True, False]
    # keywords on top of an options object win
    quiet = plan_recon(["test-eval-occ"], [M], 1, "smoke", str(tmp_path), opts, record=False)
    assert [(j.seed, j.record) for j in quiet.jobs] == [(4, False)]
    with pytest.raises(TypeError, match="plan_recon: unknown option.*'recrod'"):
        plan_recon(["test-eval-occ"], [M], 1, "smoke", str(tmp_path), opts, recrod=False)
    with pytest.raises(TypeError, match="plan_ablation: unknown option"):
        plan_ablation(["occ-loss"], ["test-eval-occ"], 1, "smoke", str(tmp_path), seeds_offset=1)
    with pytest.raises(ValueError, match="seeds: expected a whole number >= 1, got 0"):
        plan_recon(["test-eval-occ"], [M], 0, "smoke", str(tmp_path), opts)


@pytest.mark.slow
def test_a_result_of_another_config_is_stale_kept_and_recomputed(tmp_path):
    from dlp3d.eval.protocols.runner import result_state

    out, data = tmp_path / "out", tmp_path / "data"
    first = _plan(out, data, ["test-eval-blobs"], seeds=1, overrides=("train.steps=2",))
    assert run_protocol(first, out=str(out)) == 0
    job = first.jobs[0]
    assert result_state(job) == ("done", "")
    old = job.result_file().read_bytes()
    # the same job path under a changed config (a preset edit looks the same): stale, with the reason
    again = _plan(out, data, ["test-eval-blobs"], seeds=1, overrides=("train.steps=3",))
    state, detail = result_state(again.jobs[0])
    assert state == "stale" and "train.steps: 2 → 3" in detail
    # how a run executed does not make it stale
    threads = _plan(out, data, ["test-eval-blobs"], seeds=1, overrides=("train.steps=2", "train.threads=1"))
    assert result_state(threads.jobs[0])[0] == "done"
    outcomes = run_jobs(again.jobs)
    assert [o.status for o in outcomes] == ["done"]
    new = read_result(job.result_file())
    assert new["config"]["train"]["steps"] == 3 and new["preset_drift"] == ["train.steps=3"]
    kept = list(job.result_file().parent.glob("seed0.json.superseded-*"))
    assert len(kept) == 1 and kept[0].read_bytes() == old  # nothing lost
    assert json.loads(old)["preset_drift"] == ["train.steps=2"]
    assert json.loads(old)["config_key"] != new["config_key"]
    assert len(list(iter_results(out / "results"))) == 1  # the leaderboard reads the new one only


def test_a_resizable_rgbd_dataset_is_loaded_at_the_presets_image_size(tmp_path):
    """mimicgen-rgbd is captured at 128 px; the recon protocol loads it at the preset's image size (the size
    the generated RGB-D datasets have), so 3D-DLP-D's model.image_size and every baseline's input agree."""
    from dlp3d.core.data.registry import get_dataset_spec
    from dlp3d.eval.protocols.recon import GENERATE_DEFAULTS, dataset_overrides
    from dlp3d.eval.protocols.runner import Job, run_config_for

    assert get_dataset_spec("mimicgen-rgbd").resizable
    assert not get_dataset_spec("generic-shapes-rgbd").resizable
    for preset in ("smoke", "cpu", "paper"):
        size = GENERATE_DEFAULTS[preset]["image_size"]
        assert dataset_overrides("mimicgen-rgbd", preset) == (f"data.options.image_size={size}",)
        assert dataset_overrides("generic-shapes-rgbd", preset) == ()
        # voxels: data.resolution sets the size; at the cpu preset the robot voxel datasets get the tight crop
        want = ("data.options.crop=tight",) if preset == "cpu" else ()
        assert dataset_overrides("mimicgen", preset) == dataset_overrides("mimicgen-occ", preset) == want
        over = dataset_overrides("mimicgen-rgbd", preset)
        job = Job("recon", "mimicgen-rgbd", "3d-dlp-d", 0, preset, str(tmp_path), "t", overrides=over)
        cfg = run_config_for(job)
        assert cfg.data.load_options()["image_size"] == cfg.model.image_size == size
    # a user's --set comes after the dataset's override and wins
    over = (*dataset_overrides("mimicgen-rgbd", "cpu"), "data.options.image_size=128", "model.image_size=128")
    job = Job("recon", "mimicgen-rgbd", "3d-dlp-d", 0, "cpu", str(tmp_path), "recon_rgbd", overrides=over)
    assert run_config_for(job).data.load_options()["image_size"] == 128


def test_train_command_loads_a_resizable_rgbd_dataset_at_the_presets_image_size(capsys):
    """`dlp3d-eval train` applies the protocol's per-dataset overrides, so a plain train on mimicgen-rgbd
    gets the preset's image size for data and model; the user's --set still wins."""
    import json

    from dlp3d.eval.cli import main
    from dlp3d.eval.protocols.recon import GENERATE_DEFAULTS

    def resolved(*extra):
        argv = ["train", "--model", "3d-dlp-d", "--dataset", "mimicgen-rgbd", "--preset", "cpu"]
        assert main([*argv, *extra, "--print-config", "--json"]) == 0
        cfg = json.loads(capsys.readouterr().out)
        return cfg["data"]["options"].get("image_size"), cfg["model"]["image_size"]

    size = GENERATE_DEFAULTS["cpu"]["image_size"]
    assert resolved() == (size, size)
    assert resolved("--set", "data.options.image_size=128", "--set", "model.image_size=128") == (128, 128)


def test_checkpoints_are_keyed_by_what_a_run_computes_and_older_folders_are_reused(tmp_path):
    """Jobs that differ only in their data folder or thread count share a checkpoint folder (run_key); a
    folder named by the full config hash (written before run_key) is reused while no new one exists."""
    from dlp3d.core.train.config import run_key
    from dlp3d.eval.protocols.runner import Job, checkpoint_dir, run_config_for

    def job(*overrides):
        return Job("recon", "test-eval-occ", M, 0, "smoke", str(tmp_path), "t", overrides=overrides)

    a = job(f"data.root={tmp_path / 'a'}")
    b = job(f"data.root={tmp_path / 'b'}", "train.threads=3")
    ca, cb = run_config_for(a), run_config_for(b)
    assert ca.hash() != cb.hash()
    root = tmp_path / "checkpoints" / "test-eval-occ" / M
    assert checkpoint_dir(a, ca) == checkpoint_dir(b, cb) == root / run_key(ca)
    other = job("model.hidden=16")
    assert checkpoint_dir(other, run_config_for(other)) != checkpoint_dir(a, ca)
    legacy = root / ca.hash()
    legacy.mkdir(parents=True)
    assert checkpoint_dir(a, ca) == legacy  # an older run's folder, found by its full hash
    assert checkpoint_dir(b, cb) != legacy  # another data root's legacy hash is another folder
    checkpoint_dir(b, cb).mkdir(parents=True)
    assert checkpoint_dir(a, ca) == root / run_key(ca)
