"""The trainer: determinism, resume equality, validation, metrics, bf16, presets, the CLI, load_trained."""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest
import torch
import trainer_fixture as tf

from dlp3d.core.config import ConfigError
from dlp3d.core.presets import get_run_config, list_presets
from dlp3d.core.train import RunConfig, evaluate, load_trained, train
from dlp3d.core.train.checkpoint import list_checkpoints
from dlp3d.core.train.trainer import batch_indices


def _metrics(run_dir) -> list[dict]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("elapsed_s")
    return rows


def _params(path):
    model, _ = load_trained(path)
    return tf.state_of(model)


def _assert_bitwise(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


@pytest.mark.slow
def test_train_logs_every_term_validates_and_checkpoints(tmp_path):
    cfg = tf.run_config(steps=7, eval_every=3, ckpt_every=3)
    res = train(cfg, tmp_path, progress=False)
    assert res.step == 7 and res.checkpoint == tmp_path / "checkpoints" / "step_00000007"
    assert [p.name for p in list_checkpoints(tmp_path / "checkpoints")] == [
        "step_00000003",
        "step_00000006",
        "step_00000007",
    ]
    assert (tmp_path / "checkpoints" / "latest").read_text().strip() == "step_00000007"
    rows = _metrics(tmp_path)
    train_rows = [r for r in rows if r["split"] == "train"]
    val_rows = [r for r in rows if r["split"] == "val"]
    assert [r["step"] for r in train_rows] == list(range(1, 8))
    assert [r["step"] for r in val_rows] == [3, 6, 7]  # every eval_every and at the end
    for r in rows:
        assert {"loss", "rec", "reg"} <= r.keys()
        assert r["loss"] == pytest.approx(r["rec"] + r["reg"], rel=1e-5)
    assert train_rows[-1]["loss"] < train_rows[0]["loss"]  # it learns
    assert res.val_losses == pytest.approx({k: val_rows[-1][k] for k in ("loss", "rec", "reg")})
    assert set(res.train_losses) == {"loss", "rec", "reg"}
    assert json.loads((tmp_path / "run_config.json").read_text()) == cfg.to_dict()


def test_same_seed_bitwise_identical_different_seed_differs(tmp_path):
    cfg = tf.run_config(steps=4, eval_every=0, ckpt_every=0)
    train(cfg, tmp_path / "a", progress=False)
    train(cfg, tmp_path / "b", progress=False)
    train(cfg.replace(train={**cfg.train.to_dict(), "seed": 1}), tmp_path / "c", progress=False)
    pa, pb, pc = (_params(tmp_path / n) for n in "abc")
    _assert_bitwise(pa, pb)
    assert _metrics(tmp_path / "a") == _metrics(tmp_path / "b")
    assert not torch.equal(pa["enc.weight"], pc["enc.weight"])


def test_resume_gives_bitwise_same_parameters_and_loss_curve(tmp_path):
    """Uninterrupted 9 steps vs (a) 5 steps then resume to 9, (b) resume from a mid-run checkpoint."""
    cfg = tf.run_config(steps=9, eval_every=3, ckpt_every=3)
    train(cfg, tmp_path / "full", progress=False)
    full = _params(tmp_path / "full")

    short = cfg.replace(train={**cfg.train.to_dict(), "steps": 5})
    train(short, tmp_path / "split", progress=False)
    res = train(cfg, tmp_path / "split", progress=False)
    assert res.resumed_from == tmp_path / "split" / "checkpoints" / "step_00000005"
    _assert_bitwise(full, _params(tmp_path / "split"))
    # the training loss curve is identical (the split run has one extra validation row, at its end, step 5)
    curve = lambda d: [r for r in _metrics(d) if r["split"] == "train"]  # noqa: E731
    assert curve(tmp_path / "split") == curve(tmp_path / "full")

    # resume from a checkpoint in the middle: drop the newer ones (as if killed after step 6)
    import shutil

    shutil.copytree(tmp_path / "full", tmp_path / "mid")
    for name in ("step_00000009",):
        shutil.rmtree(tmp_path / "mid" / "checkpoints" / name)
    res = train(cfg, tmp_path / "mid", progress=False)
    assert res.resumed_from.name == "step_00000006"
    _assert_bitwise(full, _params(tmp_path / "mid"))
    assert _metrics(tmp_path / "mid") == _metrics(tmp_path / "full")


def _rewrite_checkpoint_file(path, text):
    """Replaces one file of a checkpoint and re-signs config.json (as an older release would have written
    it)."""
    from dlp3d.core.io import sha256_bytes
    from dlp3d.core.train.checkpoint import CONFIG_FILE, _meta_checksum

    data = text.encode()
    path.write_bytes(data)
    meta_path = path.parent / CONFIG_FILE
    meta = json.loads(meta_path.read_text())
    meta["files"][path.name] = {"sha256": sha256_bytes(data), "bytes": len(data)}
    meta["checksum"] = _meta_checksum(meta)
    meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")


def test_training_time_is_summed_over_interruptions(tmp_path):
    """trainer_state.json's train_time_s (TrainResult.train_seconds) adds each call's time; re-running a
    finished run reports the checkpoint's value; a checkpoint written before the field existed gives None."""
    cfg = tf.run_config(steps=6, eval_every=0, ckpt_every=3)
    first = train(cfg.replace(train={**cfg.train.to_dict(), "steps": 3}), tmp_path, progress=False)
    st3 = json.loads((first.checkpoint / "trainer_state.json").read_text())["train_time_s"]
    assert first.train_seconds == st3 and 0 < st3 <= first.seconds
    second = train(cfg, tmp_path, progress=False)
    st6 = json.loads((second.checkpoint / "trainer_state.json").read_text())["train_time_s"]
    assert second.train_seconds == st6 and st3 < st6 <= st3 + second.seconds + 1e-3
    again = train(cfg, tmp_path, progress=False)  # already complete: nothing trained, same total
    assert again.step == 6 and again.train_seconds == st6
    # an older checkpoint without the field: the total is unknown, not this call's time
    state = second.checkpoint / "trainer_state.json"
    old = json.loads(state.read_text())
    del old["train_time_s"]
    _rewrite_checkpoint_file(state, json.dumps(old, sort_keys=True) + "\n")
    assert train(cfg, tmp_path, progress=False).train_seconds is None


def test_resume_refuses_a_different_config_but_allows_more_steps(tmp_path):
    cfg = tf.run_config(steps=3, eval_every=0)
    train(cfg, tmp_path, progress=False)
    other = cfg.replace(train={**cfg.train.to_dict(), "lr": 1e-3, "steps": 6})
    with pytest.raises(ConfigError, match=r"train\.lr"):
        train(other, tmp_path, progress=False)
    res = train(other, tmp_path, resume=False, progress=False)  # --no-resume starts over
    assert res.resumed_from is None and res.step == 6
    assert [r["step"] for r in _metrics(tmp_path)] == list(range(1, 7))


def test_run_key_ignores_what_does_not_change_a_run_and_resume_follows_moved_data(tmp_path):
    """run_key (the protocols' checkpoint folder key) is the config hash without the data folder and the
    execution fields; a run whose data folder moved resumes (its content is checked by the manifest)."""
    from dlp3d.core.config import config_hash
    from dlp3d.core.train.config import RESULT_INVARIANT_FIELDS, run_key

    cfg = tf.run_config(steps=3, eval_every=0)
    moved = cfg.replace(
        data={**cfg.data.to_dict(), "root": str(tmp_path / "elsewhere")},
        train={**cfg.train.to_dict(), "threads": 7, "ckpt_every": 1, "log_every": 5},
    )
    assert run_key(moved) == run_key(cfg) and moved.hash() != cfg.hash()
    assert run_key(cfg) == config_hash(cfg, exclude=RESULT_INVARIANT_FIELDS) != cfg.hash()
    assert run_key(cfg.replace(train={**cfg.train.to_dict(), "lr": 1e-3})) != run_key(cfg)
    assert run_key(cfg.replace(train={**cfg.train.to_dict(), "seed": 1})) != run_key(cfg)
    train(cfg, tmp_path / "run", progress=False)
    more = moved.replace(train={**moved.train.to_dict(), "steps": 5})
    res = train(more, tmp_path / "run", progress=False)
    assert res.resumed_from is not None and res.resumed_from.name == "step_00000003" and res.step == 5


def test_data_order_is_a_seeded_permutation_per_epoch():
    n, b = 16, 4
    epoch0 = sum((batch_indices(s, n, b, seed=3) for s in range(4)), [])
    epoch1 = sum((batch_indices(s, n, b, seed=3) for s in range(4, 8)), [])
    assert sorted(epoch0) == list(range(n)) and sorted(epoch1) == list(range(n))
    assert epoch0 != epoch1
    assert batch_indices(5, n, b, seed=3) == batch_indices(5, n, b, seed=3)
    assert batch_indices(0, n, b, seed=3) != batch_indices(0, n, b, seed=4)


def test_evaluate_is_eval_mode_and_leaves_rng_untouched():
    cfg = tf.run_config()
    from torch.utils.data import DataLoader

    model = tf.TinyAE(cfg.model, tf.DatasetInfo("test-blobs", "voxels", 3, (4, 4, 4)))
    loader = DataLoader(tf.BlobDataset("val"), batch_size=4)
    torch.manual_seed(5)
    np.random.seed(5)
    random.seed(5)
    expect = (torch.rand(3), np.random.rand(), random.random())
    torch.manual_seed(5)
    np.random.seed(5)
    random.seed(5)
    a = evaluate(model, loader, torch.device("cpu"))
    got = (torch.rand(3), np.random.rand(), random.random())
    assert torch.equal(expect[0], got[0]) and expect[1:] == got[1:]
    assert a == evaluate(model, loader, torch.device("cpu"))  # eval mode: no latent noise
    assert model.training


def test_bf16_autocast_trains_finite_and_close_to_fp32(tmp_path):
    seen = {}
    orig = tf.TinyAE.forward

    def spy(self, batch):
        out = orig(self, batch)
        seen["dtype"] = out["z"].dtype
        return out

    tf.TinyAE.forward = spy
    try:
        cfg = tf.run_config(steps=3, eval_every=0, bf16=True)
        res16 = train(cfg, tmp_path / "bf16", progress=False)
    finally:
        tf.TinyAE.forward = orig
    assert seen["dtype"] == torch.bfloat16
    res32 = train(tf.run_config(steps=3, eval_every=0), tmp_path / "fp32", progress=False)
    assert all(np.isfinite(v) for v in res16.train_losses.values())
    assert res16.train_losses["rec"] == pytest.approx(res32.train_losses["rec"], rel=0.05)
    assert res16.train_losses["rec"] != res32.train_losses["rec"]


def test_threads_from_config(tmp_path):
    before = torch.get_num_threads()
    try:
        train(tf.run_config(steps=1, eval_every=0, threads=2), tmp_path, progress=False)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_load_trained_returns_eval_model_and_config(tmp_path):
    cfg = tf.run_config(steps=2, eval_every=0)
    res = train(cfg, tmp_path, progress=False)
    model, run_cfg = load_trained(tmp_path)  # the run folder resolves to its newest checkpoint
    assert not model.training and run_cfg == cfg and isinstance(run_cfg, RunConfig)
    model2, _ = load_trained(res.checkpoint)
    _assert_bitwise(tf.state_of(model), tf.state_of(model2))


def test_run_config_json_round_trip_and_strict_fields():
    from dlp3d.core.data.registry import DatasetSpec, register_dataset

    register_dataset(DatasetSpec("test-pixels", "rgbd", 4, lambda root, split: None, lambda root: True))
    cfg = get_run_config(
        "test-tiny-ae", "test-blobs", "cpu", ["train.steps=11", "model.hidden=5", "data.options.resolution=4"]
    )
    assert cfg.train.steps == 11 and cfg.model.hidden == 5 and cfg.preset == "cpu"
    assert cfg.data.options == {"resolution": 4} and cfg.data.dataset == "test-blobs"
    back = RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and type(back.model) is tf.TinyConfig
    bad = cfg.to_dict()
    bad["model"]["hiden"] = 3
    with pytest.raises(ConfigError, match=r"RunConfig\.model: unknown field\(s\) \['hiden'\]"):
        RunConfig.from_dict(bad)
    with pytest.raises(ConfigError, match="unknown preset 'fast'"):
        get_run_config("test-tiny-ae", "test-blobs", "fast")
    with pytest.raises(ConfigError, match="unknown model 'nope'"):
        get_run_config("nope", "test-blobs", "smoke")
    with pytest.raises(ConfigError, match=r"TrainConfig\.batch_size: must be >= 1"):
        get_run_config("test-tiny-ae", "test-blobs", "smoke", ["train.batch_size=0"])
    with pytest.raises(
        ConfigError, match="'test-tiny-ae' trains on voxels datasets; 'test-pixels' is 'rgbd'"
    ):
        get_run_config("test-tiny-ae", "test-pixels", "smoke")
    with pytest.raises(ConfigError, match="unknown dataset 'nope'"):
        get_run_config("test-tiny-ae", "nope", "smoke")
    assert list_presets() == ["smoke", "cpu", "paper"]


def test_model_protocol_violation_is_named(tmp_path):
    orig = tf.TinyAE.loss
    tf.TinyAE.loss = lambda self, batch, out: {"rec": orig(self, batch, out)["rec"]}
    try:
        with pytest.raises(TypeError, match="TinyAE.loss.*'loss'"):
            train(tf.run_config(steps=1, eval_every=0), tmp_path, progress=False)
    finally:
        tf.TinyAE.loss = orig


def test_cli_trains_resumes_and_prints_config(tmp_path, capsys):
    from dlp3d.eval.cli import main

    args = [
        "train",
        "--model",
        "test-tiny-ae",
        "--dataset",
        "test-blobs",
        "--preset",
        "smoke",
        "--out",
        str(tmp_path),
        "--steps",
        "4",
        "--no-progress",
        "--set",
        "train.eval_every=2",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "done: step 4" in out and "step_00000004" in out
    assert main(args[:-5] + ["--steps", "6", "--no-progress"]) == 0  # resumes from step 4
    assert "resuming from" in capsys.readouterr().err
    assert main(["train", "--model", "test-tiny-ae", "--dataset", "test-blobs", "--print-config"]) == 0
    shown = capsys.readouterr().out
    assert "lr = 0.01  # Adam learning rate" in shown and "hidden = 8" in shown
    assert main(["train", "--model", "test-tiny-ae", "--dataset", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown dataset 'nope'" in capsys.readouterr().err


def test_dataloader_workers_give_the_same_run(tmp_path):
    cfg = tf.run_config(steps=3, eval_every=0, ckpt_every=0)
    train(cfg, tmp_path / "w0", progress=False)
    train(cfg.replace(train={**cfg.train.to_dict(), "num_workers": 2}), tmp_path / "w2", progress=False)
    _assert_bitwise(_params(tmp_path / "w0"), _params(tmp_path / "w2"))


def test_grad_clip_bounds_the_update(tmp_path):
    cfg = tf.run_config(steps=1, eval_every=0, ckpt_every=0)
    init = tf.state_of(tf.TinyAE(cfg.model, tf.DatasetInfo("test-blobs", "voxels", 3, (4, 4, 4))))
    torch.manual_seed(0)
    train(cfg, tmp_path / "free", progress=False)
    train(cfg.replace(train={**cfg.train.to_dict(), "grad_clip": 1e-9}), tmp_path / "clip", progress=False)
    free, clip = _params(tmp_path / "free"), _params(tmp_path / "clip")
    step = lambda p: max((p[k] - init[k]).abs().max().item() for k in p)  # noqa: E731
    # Adam's first step is lr * g / (|g| + eps): clipping |g| far below eps shrinks it by orders of magnitude
    assert step(free) > 0.5 * cfg.train.lr and step(clip) < 0.01 * cfg.train.lr
    logged = [json.loads(x) for x in (tmp_path / "clip" / "metrics.jsonl").read_text().splitlines()]
    assert logged[0]["grad_norm"] > 1e-6  # the logged norm is the one before clipping


def test_fields_added_later_keep_hashes_diffs_and_resume():
    """doc(compat=...): a field added after configs were hashed keeps old hashes at its compat value, and
    records without it compare equal to the compat value (results, leaderboard labels, resume checks)."""
    from dataclasses import dataclass

    from dlp3d.core.config import Config, compat_values, config_diff, config_hash, doc
    from dlp3d.core.train.trainer import ResumeMismatchError, _check_resumable

    @dataclass
    class Old(Config):
        lr: float = doc(1e-3, "lr")

    @dataclass
    class New(Config):
        lr: float = doc(1e-3, "lr")
        gate: bool = doc(True, "added later; True behaves as before", compat=True)

    assert config_hash(New()) == config_hash(Old())
    assert config_hash(New(gate=False)) != config_hash(Old())
    old, cv = Old().to_dict(), compat_values(New())
    assert cv == {"gate": True}
    assert config_diff(old, New().to_dict(), compat=cv) == {}
    assert config_diff(old, New(gate=False).to_dict(), compat=cv) == {"gate": (True, False)}
    assert config_diff(old, New().to_dict()) == {"gate": (None, True)}  # without compat: a difference
    _check_resumable({"model": old}, {"model": New().to_dict()}, Path("ck"), 0, {"model.gate": True})
    with pytest.raises(ResumeMismatchError, match="gate"):
        _check_resumable(
            {"model": old}, {"model": New(gate=False).to_dict()}, Path("ck"), 0, {"model.gate": True}
        )


def test_bf16_warning_names_the_fp32_override_on_cpus_without_native_bf16(monkeypatch):
    import torch

    from dlp3d.core.train import trainer

    cpu = torch.device("cpu")
    monkeypatch.setattr(trainer, "cpu_has_native_bf16", lambda: False)
    msg = trainer.bf16_warning(cpu, True)
    assert msg is not None and "train.bf16=false" in msg
    assert trainer.bf16_warning(cpu, False) is None  # fp32 runs say nothing
    monkeypatch.setattr(trainer, "cpu_has_native_bf16", lambda: True)
    assert trainer.bf16_warning(cpu, True) is None  # AMX / AVX512-BF16: bf16 is the fast path
