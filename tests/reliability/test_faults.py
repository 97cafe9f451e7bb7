"""Fault injection for training: SIGKILL + resume, damaged checkpoints, bad configs, NaN loss/gradient."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

FIXTURES = Path(__file__).resolve().parents[1] / "core"
sys.path.insert(0, str(FIXTURES))

import trainer_fixture as tf  # noqa: E402

from dlp3d.core.config import ConfigError  # noqa: E402
from dlp3d.core.data.registry import DatasetSpec, register_dataset  # noqa: E402
from dlp3d.core.io import CorruptFileError  # noqa: E402
from dlp3d.core.train import NonFiniteError, RunConfig, load_trained, train  # noqa: E402
from dlp3d.core.train.checkpoint import list_checkpoints, verify_checkpoint  # noqa: E402
from dlp3d.core.train.trainer import batch_indices  # noqa: E402
from dlp3d.eval.cli import main as cli  # noqa: E402

BASE = ["--model", "test-tiny-ae", "--dataset", "test-blobs", "--preset", "smoke", "--no-progress"]


def _rows(run_dir: Path) -> list[dict]:
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("elapsed_s")
    return rows


def _params(run_dir: Path) -> dict[str, torch.Tensor]:
    return tf.state_of(load_trained(run_dir)[0])


@pytest.mark.slow
def test_sigkill_or_sigterm_mid_run_then_resume_is_bitwise_identical(tmp_path):
    """Two training subprocesses run side by side; one gets SIGKILL, the other SIGTERM (deferred: it
    checkpoints the step it is in, then ends by the signal). Both resume to the parameters of an uninterrupted
    run."""
    steps = 12
    sets = ["train.ckpt_every=2", "train.eval_every=4", "model.step_delay=0.15", "train.threads=1"]
    overrides = sum((["--set", s] for s in sets), [])
    code = (
        f"import sys; sys.path.insert(0, {str(FIXTURES)!r}); import torch; torch.set_num_threads(1); "
        "import trainer_fixture; from dlp3d.eval.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    runs = {signal.SIGKILL: tmp_path / "killed", signal.SIGTERM: tmp_path / "terminated"}
    procs = {
        sig: subprocess.Popen(
            [
                sys.executable,
                "-c",
                code,
                "train",
                *BASE,
                "--steps",
                str(steps),
                "--out",
                str(out),
                *overrides,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**os.environ, "CUDA_VISIBLE_DEVICES": ""},
        )
        for sig, out in runs.items()
    }
    try:
        # Both are watched at once and each is signalled 0.2 s after its own step-4 checkpoint appears (inside
        # step 5-6, or the step-6 checkpoint write): waiting for one first would let the other run to its end.
        deadline = time.time() + 240
        seen: dict[int, float] = {}  # signal -> when its process's step-4 checkpoint was first seen
        signalled: set[int] = set()
        while len(signalled) < len(procs):
            for sig, proc in procs.items():
                if sig in signalled:
                    continue
                assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
                if sig not in seen and (runs[sig] / "checkpoints" / "step_00000004").exists():
                    seen[sig] = time.time()
                if sig in seen and time.time() >= seen[sig] + 0.2:
                    proc.send_signal(sig)
                    signalled.add(sig)
            assert time.time() < deadline, "the training subprocesses made no progress"
            time.sleep(0.01)
        for proc in procs.values():
            proc.wait(timeout=60)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
    assert procs[signal.SIGKILL].returncode == -signal.SIGKILL
    term = procs[signal.SIGTERM]
    assert term.returncode == -signal.SIGTERM, term.stderr.read().decode()[-2000:]  # ends as SIGTERM would
    assert "SIGTERM: stopped after step" in term.stderr.read().decode()
    for sig, out in runs.items():
        done = [int(p.name[5:]) for p in list_checkpoints(out / "checkpoints")]
        assert done and max(done) < steps, sig  # really interrupted mid-run
        if (
            sig == signal.SIGTERM
        ):  # the graceful stop checkpointed the step it was in (not only multiples of 2)
            assert json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])["step"] == max(done)

    full = tmp_path / "full"
    assert cli(["train", *BASE, "--steps", str(steps), "--out", str(full), *overrides]) == 0
    b = _params(full)
    for out in runs.values():
        assert cli(["train", *BASE, "--steps", str(steps), "--out", str(out), *overrides]) == 0
        a = _params(out)
        assert all(torch.equal(a[k], b[k]) for k in a)  # bitwise
        assert _rows(out) == _rows(full)  # the same loss curve, train and val, no duplicated or lost rows


def test_truncated_or_corrupted_checkpoints_are_detected(tmp_path, capsys):
    run = tmp_path / "run"
    assert cli(["train", *BASE, "--steps", "4", "--out", str(run), "--set", "train.ckpt_every=2"]) == 0
    ck2, ck4 = run / "checkpoints" / "step_00000002", run / "checkpoints" / "step_00000004"
    data = (ck4 / "model.safetensors").read_bytes()
    (ck4 / "model.safetensors").write_bytes(data[: len(data) // 2])  # truncated, as by a full disk

    with pytest.raises(CorruptFileError) as err:
        load_trained(ck4)
    msg = str(err.value)
    assert str(ck4 / "model.safetensors") in msg and "truncated" in msg and "To fix: delete" in msg

    capsys.readouterr()
    assert cli(["train", *BASE, "--steps", "6", "--out", str(run)]) == 0  # resumes from the older valid one
    err_text = capsys.readouterr().err
    assert "skipping corrupt checkpoint" in err_text and f"resuming from {ck2}" in err_text

    # every checkpoint damaged: resume refuses, naming the newest and what to do
    for ck in list_checkpoints(run / "checkpoints"):
        blob = bytearray((ck / "optim.safetensors").read_bytes())
        blob[-1] ^= 0x55
        (ck / "optim.safetensors").write_bytes(bytes(blob))
    assert cli(["train", *BASE, "--steps", "8", "--out", str(run)]) == 1
    err_text = capsys.readouterr().err
    assert "step_00000006" in err_text and "SHA-256 mismatch" in err_text and "--no-resume" in err_text


def test_killed_between_checkpoint_rename_and_pointer_update(tmp_path):
    run = tmp_path / "run"
    train(tf.run_config(steps=4, ckpt_every=2, eval_every=0), run, progress=False)
    (run / "checkpoints" / "latest").write_text("step_00000002\n")  # pointer lagging behind
    res = train(tf.run_config(steps=5, ckpt_every=2, eval_every=0), run, progress=False)
    assert res.resumed_from.name == "step_00000004"


def test_config_errors_name_the_field(tmp_path, capsys):
    for setting, expected in [
        ("train.lr=fast", "RunConfig.train.lr: expected float, got str ('fast')"),
        ("train.stepz=3", "unknown field 'stepz'"),
        ("model.hidden=[1]", "RunConfig.model.hidden: expected int"),
        ("train.bf16=maybe", "RunConfig.train.bf16: expected bool"),
        ("train.device=tpu", "TrainConfig.device"),
    ]:
        assert cli(["train", *BASE, "--out", str(tmp_path), "--set", setting]) == 2, setting
        assert expected in capsys.readouterr().err, setting
    assert cli(["train", *BASE, "--out", str(tmp_path), "--set", "data.options.bogus=1"]) == 1
    assert "dataset 'test-blobs' does not accept the load options ['bogus']" in capsys.readouterr().err
    saved = tf.run_config().to_dict()
    saved["train"]["ckpt_evry"] = 5
    with pytest.raises(ConfigError, match=r"RunConfig\.train: unknown field\(s\) \['ckpt_evry'\]"):
        RunConfig.from_dict(saved)
    saved = tf.run_config().to_dict()
    saved["model_name"] = "no-such-model"
    with pytest.raises(ConfigError, match="RunConfig.model_name: unknown model 'no-such-model'"):
        RunConfig.from_dict(saved)


def test_missing_dataset_says_how_to_get_it(tmp_path, capsys):
    register_dataset(
        DatasetSpec(
            name="test-absent",
            kind="voxels",
            channels=3,
            load=lambda root, split: None,
            is_available=lambda root: False,
            instructions="put the files in <root>/absent",
        )
    )
    rc = cli(
        [
            "train",
            "--model",
            "test-tiny-ae",
            "--dataset",
            "test-absent",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert rc == 1
    assert "test-absent" in (err := capsys.readouterr().err) and "put the files in" in err


def _nan_config(**kw):
    # the NaN sample sits in the batch of 0-based step 2, so steps 1-2 are clean and checkpointed
    k = batch_indices(2, tf.SPLIT_SIZES["train"], 4, seed=0)[0]
    return tf.run_config(steps=6, ckpt_every=1, eval_every=0, data_options={"nan_index": k}, **kw)


def test_nan_loss_stops_the_run_without_a_poisoned_checkpoint(tmp_path, capsys):
    with pytest.raises(NonFiniteError) as err:
        train(_nan_config(), tmp_path, progress=False)
    e = err.value
    assert e.step == 3 and not torch.isfinite(torch.tensor(e.terms["loss"]))
    assert "step 3" in str(e) and "loss=nan" in str(e) and "rec=nan" in str(e)
    assert [p.name for p in list_checkpoints(tmp_path / "checkpoints")] == ["step_00000001", "step_00000002"]
    assert e.last_checkpoint == tmp_path / "checkpoints" / "step_00000002"
    verify_checkpoint(e.last_checkpoint)
    model, _ = load_trained(tmp_path)
    assert all(torch.isfinite(v).all() for v in model.state_dict().values())
    report = json.loads((tmp_path / "nonfinite_report.json").read_text())
    assert report["step"] == 3 and report["terms"]["loss"] == "nan"
    assert [r["step"] for r in _rows(tmp_path)] == [1, 2]  # nothing logged for the poisoned step
    # the CLI reports it and exits non-zero
    capsys.readouterr()
    k = batch_indices(2, tf.SPLIT_SIZES["train"], 4, seed=0)[0]
    rc = cli(
        [
            "train",
            *BASE,
            "--out",
            str(tmp_path / "cli"),
            "--set",
            f"data.options.nan_index={k}",
            "--set",
            "train.eval_every=0",
            "--set",
            "train.ckpt_every=1",
        ]
    )
    assert rc == 1 and "training stopped at step 3" in capsys.readouterr().err


def test_nan_gradient_with_finite_loss_is_caught(tmp_path):
    orig = tf.TinyAE.loss

    def loss(self, batch, out):
        terms = orig(self, batch, out)
        trap = torch.sqrt((self.enc.weight * 0).sum())  # value 0, gradient 0 * inf = NaN
        return {**terms, "loss": terms["loss"] + trap}

    tf.TinyAE.loss = loss
    try:
        with pytest.raises(NonFiniteError, match="the gradient norm became non-finite") as err:
            train(tf.run_config(steps=3, eval_every=0), tmp_path, progress=False)
    finally:
        tf.TinyAE.loss = orig
    assert err.value.step == 1 and all(v == v for v in err.value.terms.values())  # loss terms finite
    assert list_checkpoints(tmp_path / "checkpoints") == []


def test_checkpoint_that_does_not_fit_the_model_is_named(tmp_path):
    from dlp3d.core.train.trainer import _load_weights

    info = tf.DatasetInfo("test-blobs", "voxels", 3, (4, 4, 4))
    small = tf.TinyAE(tf.TinyConfig(hidden=5), info)
    with pytest.raises(ValueError, match=r"does not fit TinyAE.*enc\.weight: checkpoint \(8, 3, 3, 3, 3\)"):
        _load_weights(
            small, tf.TinyAE(tf.TinyConfig(hidden=8), info).state_dict(), tmp_path / "step_00000001"
        )


def test_a_second_process_on_the_same_run_dir_is_refused(tmp_path):
    from dlp3d.core.train import RunDirBusyError
    from dlp3d.core.train.trainer import _lock_run_dir

    held = _lock_run_dir(tmp_path)  # as if another live training process were writing here
    try:
        with pytest.raises(
            RunDirBusyError, match=f"in use by another training process \\(pid {os.getpid()}\\)"
        ):
            train(tf.run_config(steps=1, eval_every=0), tmp_path, progress=False)
        assert list_checkpoints(tmp_path / "checkpoints") == []
    finally:
        held.close()
    assert train(tf.run_config(steps=1, eval_every=0), tmp_path, progress=False).step == 1  # lock released
