"""Learning-rate schedules of the representation trainer: the rates against hand-computed values, a
constant-rate run branched into a 'wsd' decay equals a fresh 'wsd' run bitwise, and a resume that would
rewrite past rates is refused."""

import json
import math
import shutil

import pytest
import torch
import trainer_fixture as tf

from dlp3d.core.config import ConfigError
from dlp3d.core.train import load_trained, train
from dlp3d.core.train.schedule import lr_at, same_lr_history


def test_rates_against_hand_computed_values():
    kw = {"lr": 1.0, "steps": 10}
    assert [lr_at(t, **kw) for t in range(10)] == [1.0] * 10
    # warm-up: (t + 1) / 4 for the first four steps
    assert [lr_at(t, **kw, warmup_steps=4) for t in range(5)] == [0.25, 0.5, 0.75, 1.0, 1.0]
    # cosine from step 0 to step 10: 0.5 (1 + cos(pi t / 10)), towards lr_min = 0.2
    assert lr_at(5, **kw, schedule="cosine") == pytest.approx(0.5)
    assert lr_at(5, **kw, schedule="cosine", lr_min=0.2) == pytest.approx(0.2 + 0.8 * 0.5)
    assert lr_at(2, **kw, schedule="cosine") == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.2)))
    # wsd, decay over the last 4 steps: 1 at steps 0-5, then 1, 0.75, 0.5, 0.25 at steps 6-9
    wsd = [lr_at(t, **kw, schedule="wsd", decay_steps=4) for t in range(10)]
    assert wsd == pytest.approx([1.0] * 7 + [0.75, 0.5, 0.25])
    wsd_min = [lr_at(t, **kw, schedule="wsd", decay_steps=4, lr_min=0.2) for t in range(6, 10)]
    assert wsd_min == pytest.approx([1.0, 0.8, 0.6, 0.4])
    with pytest.raises(ValueError, match="step"):
        lr_at(0, **kw, schedule="step")


def test_same_lr_history_finds_the_first_step_that_differs():
    const = {"lr": 1.0, "steps": 10, "schedule": "constant"}
    wsd = {"lr": 1.0, "steps": 10, "schedule": "wsd", "decay_steps": 4}
    assert same_lr_history(const, wsd, 7) is None
    assert same_lr_history(const, wsd, 8) == 7
    assert same_lr_history(const, {**const, "steps": 50}, 10) is None


def test_config_validates_the_schedule():
    cfg = tf.run_config()
    with pytest.raises(ConfigError, match="lr_schedule"):
        cfg.replace(train={**cfg.train.to_dict(), "lr_schedule": "linear"}).validate()
    with pytest.raises(ConfigError, match="lr_decay_steps"):
        cfg.replace(train={**cfg.train.to_dict(), "lr_schedule": "wsd"}).validate()
    with pytest.raises(ConfigError, match="lr_min"):
        cfg.replace(train={**cfg.train.to_dict(), "lr_min": 1.0}).validate()


def _logged_lr(run_dir) -> list[float]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [r["lr"] for r in rows if r["split"] == "train"]


def test_a_constant_run_branched_into_a_decay_equals_a_fresh_decay_run(tmp_path):
    base = tf.run_config(steps=6, eval_every=0, ckpt_every=3, log_every=1, lr=1e-3)
    wsd = base.replace(train={**base.train.to_dict(), "steps": 9, "lr_schedule": "wsd", "lr_decay_steps": 3})
    train(base, tmp_path / "const", progress=False)
    train(wsd, tmp_path / "fresh", progress=False)
    # rates actually applied: constant, then 1e-3 · (1, 2/3, 1/3) over steps 7-9
    assert _logged_lr(tmp_path / "fresh") == pytest.approx([1e-3] * 7 + [2e-3 / 3, 1e-3 / 3])
    # branch: the constant run's checkpoint at step 6 finished under the decay (steps 0-5 have the same rates)
    shutil.copytree(tmp_path / "const", tmp_path / "branch")
    res = train(wsd, tmp_path / "branch", progress=False)
    assert res.resumed_from.name == "step_00000006"
    fresh = tf.state_of(load_trained(tmp_path / "fresh")[0])
    branch = tf.state_of(load_trained(tmp_path / "branch")[0])
    for k in fresh:
        assert torch.equal(fresh[k], branch[k]), k
    assert _logged_lr(tmp_path / "branch") == _logged_lr(tmp_path / "fresh")


def test_a_resume_that_would_change_past_rates_is_refused(tmp_path):
    base = tf.run_config(steps=6, eval_every=0, ckpt_every=3, lr=1e-3)
    train(base, tmp_path, progress=False)
    # a decay over steps 4-7: step 5 (rate 0.75e-3) was trained at the constant rate
    early = base.replace(
        train={**base.train.to_dict(), "steps": 8, "lr_schedule": "wsd", "lr_decay_steps": 4}
    )
    with pytest.raises(ConfigError, match=r"step 5 would have had learning rate"):
        train(early, tmp_path, progress=False)
    cosine = base.replace(train={**base.train.to_dict(), "steps": 12, "lr_schedule": "cosine"})
    with pytest.raises(ConfigError, match=r"train\.lr_schedule"):
        train(cosine, tmp_path, progress=False)
    # a longer constant run still resumes
    longer = base.replace(train={**base.train.to_dict(), "steps": 7})
    assert train(longer, tmp_path, progress=False).resumed_from.name == "step_00000006"
