"""Checkpoints: round trip, atomic layout, integrity checks, fallback to an older valid checkpoint."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest
import torch
import trainer_fixture as tf
from safetensors.torch import load_file

from dlp3d.core.io import CorruptFileError
from dlp3d.core.train.checkpoint import (
    FORMAT_VERSION,
    PoisonedStateError,
    capture_rng_state,
    find_resume_checkpoint,
    list_checkpoints,
    load_checkpoint,
    restore_rng_state,
    save_checkpoint,
    unflatten_optimizer,
    verify_checkpoint,
)


def _model_and_optim():
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, eps=1e-6)
    for _ in range(2):
        opt.zero_grad()
        model(torch.randn(5, 3)).square().mean().backward()
        opt.step()
    return model, opt


def _save(root, step, model, opt, keep_last=0):
    return save_checkpoint(
        root,
        step,
        model.state_dict(),
        opt.state_dict(),
        {"history": [{"step": step}]},
        {"some": "config"},
        extra_meta={"dataset_info": {}},
        keep_last=keep_last,
    )


def test_round_trip_restores_model_optimizer_and_state(tmp_path):
    model, opt = _model_and_optim()
    path = _save(tmp_path, 7, model, opt)
    assert sorted(p.name for p in path.iterdir()) == [
        "config.json",
        "model.safetensors",
        "optim.safetensors",
        "trainer_state.json",
    ]
    meta = json.loads((path / "config.json").read_text())
    assert meta["format_version"] == FORMAT_VERSION and meta["step"] == 7
    assert meta["run_config"] == {"some": "config"} and len(meta["config_hash"]) == 12
    assert set(meta["files"]) == {"model.safetensors", "optim.safetensors", "trainer_state.json"}
    assert meta["torch_version"] == torch.__version__ and "hardware" in meta and "git_revision" in meta
    assert "state.0.exp_avg" in load_file(path / "optim.safetensors")  # Adam state flattened

    ck = load_checkpoint(path)
    assert ck.step == 7 and ck.trainer_state["history"] == [{"step": 7}]
    for k, v in model.state_dict().items():
        assert torch.equal(ck.model_state[k], v)
    model2, opt2 = _model_and_optim()
    opt2 = torch.optim.Adam(model2.parameters(), lr=5.0)
    opt2.load_state_dict(unflatten_optimizer(ck.optim_tensors, ck.trainer_state["optimizer"]))
    a, b = opt.state_dict(), opt2.state_dict()
    assert a["param_groups"] == b["param_groups"]
    for pid in a["state"]:
        for key, val in a["state"][pid].items():
            assert torch.equal(val, b["state"][pid][key]), (pid, key)


def test_atomic_layout_latest_pointer_and_pruning(tmp_path):
    model, opt = _model_and_optim()
    for step in (1, 2, 3, 4):
        _save(tmp_path, step, model, opt, keep_last=2)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step_00000003", "step_00000004"]
    assert (tmp_path / "latest").read_text().strip() == "step_00000004"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp dirs or files left
    # a temp dir left by a process killed mid-write is ignored and cleaned on resume
    (tmp_path / ".tmp-step_00000005-123-abcd").mkdir()
    (tmp_path / ".tmp-step_00000005-123-abcd" / "model.safetensors").write_bytes(b"half")
    assert find_resume_checkpoint(tmp_path) == tmp_path / "step_00000004"
    assert (tmp_path / ".tmp-step_00000005-123-abcd").exists()  # a reader never deletes a live writer's files
    assert find_resume_checkpoint(tmp_path, clean=True) == tmp_path / "step_00000004"  # the run's owner does
    assert not (tmp_path / ".tmp-step_00000005-123-abcd").exists()


@pytest.mark.parametrize(
    "damage, message",
    [
        (
            lambda p: (p / "model.safetensors").write_bytes((p / "model.safetensors").read_bytes()[:-9]),
            "truncated or padded",
        ),
        (lambda p: _flip_byte(p / "optim.safetensors"), "SHA-256 mismatch"),
        (lambda p: (p / "trainer_state.json").unlink(), "missing from the checkpoint"),
        (lambda p: (p / "config.json").write_text((p / "config.json").read_text()[:50]), "not valid JSON"),
        (lambda p: _edit_meta(p, step=99), "checksum mismatch"),
        (
            lambda p: _edit_meta(p, format_version=999, fix_checksum=True),
            "unsupported checkpoint format_version",
        ),
    ],
    ids=["truncated", "bitflip", "missing-file", "truncated-config", "edited-config", "future-format"],
)
def test_damaged_checkpoint_is_reported_with_path_and_remedy(tmp_path, damage, message):
    model, opt = _model_and_optim()
    path = _save(tmp_path, 3, model, opt)
    damage(path)
    with pytest.raises(CorruptFileError, match=message) as err:
        load_checkpoint(path)
    assert str(tmp_path) in str(err.value) and "To fix: delete" in str(err.value)


def _flip_byte(p):
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0xFF
    p.write_bytes(bytes(data))


def _edit_meta(path, fix_checksum=False, **changes):
    from dlp3d.core.train.checkpoint import _meta_checksum

    meta = json.loads((path / "config.json").read_text())
    meta.update(changes)
    if fix_checksum:
        meta["checksum"] = _meta_checksum(meta)
    (path / "config.json").write_text(json.dumps(meta))


def test_resume_skips_corrupt_newest_only_if_an_older_valid_one_exists(tmp_path):
    model, opt = _model_and_optim()
    _save(tmp_path, 2, model, opt)
    newest = _save(tmp_path, 4, model, opt)
    _flip_byte(newest / "model.safetensors")
    messages = []
    assert find_resume_checkpoint(tmp_path, log=messages.append) == tmp_path / "step_00000002"
    assert any("skipping corrupt checkpoint" in m and "step_00000004" in m for m in messages)
    assert any("older valid checkpoint" in m for m in messages)
    _flip_byte(tmp_path / "step_00000002" / "model.safetensors")
    with pytest.raises(CorruptFileError, match="step_00000004"):
        find_resume_checkpoint(tmp_path, log=messages.append)
    assert find_resume_checkpoint(tmp_path / "empty") is None


def test_nonfinite_state_is_never_written(tmp_path):
    model, opt = _model_and_optim()
    with torch.no_grad():
        model[0].weight[0, 0] = float("nan")
    with pytest.raises(PoisonedStateError, match="0.weight"):
        _save(tmp_path, 1, model, opt)
    assert list_checkpoints(tmp_path) == [] and not (tmp_path / "latest").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]


def test_rng_state_round_trip():
    torch.manual_seed(1)
    np.random.seed(1)
    random.seed(1)
    state = json.loads(json.dumps(capture_rng_state()))  # must survive JSON
    a = (torch.randn(4), np.random.randn(3), random.random())
    restore_rng_state(state)
    b = (torch.randn(4), np.random.randn(3), random.random())
    assert torch.equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]


def test_trained_run_checkpoint_verifies_and_records_dataset_info(tmp_path):
    from dlp3d.core.train import train

    res = train(tf.run_config(steps=2, eval_every=0), tmp_path, progress=False)
    meta = verify_checkpoint(res.checkpoint)
    assert meta["dataset_info"] == {
        "name": "test-blobs",
        "kind": "voxels",
        "channels": 3,
        "spatial_shape": [4, 4, 4],
        "views": None,
        "num_train": 16,
        "data_checksum": None,  # the test dataset has no manifest
    }
    assert meta["model_name"] == "test-tiny-ae"
    st = json.loads((res.checkpoint / "trainer_state.json").read_text())
    assert st["step"] == 2 and st["data_order"]["next_step"] == 2 and len(st["rng"]) == 1


def test_tied_and_view_tensors_are_saved(tmp_path):
    model, opt = _model_and_optim()
    tied = torch.nn.Linear(4, 4)
    state = {**model.state_dict(), "tied.a": tied.weight, "tied.b": tied.weight, "view": tied.weight[1:3]}
    path = save_checkpoint(tmp_path, 1, state, opt.state_dict(), {}, {})
    got = load_checkpoint(path).model_state
    for k in ("tied.a", "tied.b", "view"):
        assert torch.equal(got[k], state[k]), k
    assert got["view"].shape == (2, 4)


def test_check_checkpoint_kind_names_the_mismatch(tmp_path):
    from dlp3d.core.io import CorruptFileError
    from dlp3d.core.train.checkpoint import CheckpointData, check_checkpoint_kind

    ck = CheckpointData(tmp_path, 3, {"run_config": {"kind": "equidiff"}}, {}, {}, {})
    assert check_checkpoint_kind(ck, "equidiff", "x") is ck
    with pytest.raises(CorruptFileError, match="holds a 'equidiff' checkpoint, not 'ec-diffuser'"):
        check_checkpoint_kind(ck, "ec-diffuser", "point at an EC-Diffuser policy run directory")


def test_revision_is_dirty_only_for_code_edits(tmp_path):
    import subprocess

    from dlp3d.core.train.checkpoint import revision_of

    def git(*a):
        subprocess.run(["git", "-C", str(tmp_path), *a], check=True, capture_output=True)

    assert revision_of(tmp_path) is None  # not a checkout
    git("init", "-q")
    git("config", "user.email", "t@t")
    git("config", "user.name", "t")
    (tmp_path / "packages").mkdir()
    (tmp_path / "packages" / "m.py").write_text("x = 1\n")
    (tmp_path / "README.md").write_text("hi\n")
    git("add", "-A")
    git("commit", "-qm", "c")
    head = subprocess.run(["git", "-C", str(tmp_path), "rev-parse", "HEAD"], capture_output=True, text=True)
    clean = head.stdout.strip()
    sub = tmp_path / "packages"
    assert revision_of(sub) == clean
    (tmp_path / "README.md").write_text("edited docs\n")  # not code: still clean
    (tmp_path / "results.json").write_text("{}\n")
    assert revision_of(sub) == clean
    (tmp_path / "packages" / "new.py").write_text("y = 2\n")  # an untracked module can be imported: dirty
    assert revision_of(sub) == clean + "-dirty"
    (tmp_path / "packages" / "new.py").unlink()
    (tmp_path / "packages" / "m.py").write_text("x = 2\n")
    assert revision_of(sub) == clean + "-dirty"
