"""The contract every registered policy family keeps (:class:`dlp3d.core.policies.BasePolicy`), tiny.

Parametrised over :func:`dlp3d.core.policies.list_policies`: a new family registers itself and adds one
entry to ``CASES`` (its tiny episodes and how a batch becomes an observation); the test fails until it does.
"""

from __future__ import annotations

import shutil

import pytest
import torch

import dlp3d.baselines.equidiff  # noqa: F401  (registers equidiff)
import dlp3d.policy.ec_diffuser  # noqa: F401  (registers ec-diffuser)
from dlp3d.core.config import ConfigError
from dlp3d.core.io import CorruptFileError
from dlp3d.core.policies import get_policy_class, list_policies, load_policy, read_meta, train_policy

H, EXE, T = 4, 2, 7


def _token_episodes(g: torch.Generator) -> list[dict[str, torch.Tensor]]:
    return [
        {
            "particles": torch.randn(T, 3, 12, generator=g),
            "proprio": torch.randn(T, 10, generator=g),
            "action": torch.randn(T, 7, generator=g),
        }
        for _ in range(2)
    ]


def _voxel_episodes(g: torch.Generator) -> list[dict[str, torch.Tensor]]:
    return [
        {
            "voxels": torch.randint(0, 256, (T, 3, 8, 8, 8), generator=g, dtype=torch.uint8),
            "proprio": torch.randn(T, 10, generator=g),
            "action": torch.randn(T, 7, generator=g),
        }
        for _ in range(2)
    ]


#: per family: (tiny episodes, the observation of slot 0 of a batch)
CASES = {
    "ec-diffuser": (
        _token_episodes,
        lambda b: {"particles": b["particles"][:, 0], "proprio": b["proprio"][:, 0]},
    ),
    "equidiff": (_voxel_episodes, lambda b: {"voxels": b["voxels"], "proprio": b["proprio"]}),
}


def _setup(name: str):
    cls = get_policy_class(name)
    episodes, obs_of = CASES[name]
    mcfg, tcfg = cls.config_class.preset("smoke", H, EXE)
    tcfg = tcfg.replace(batch_size=4, steps=4, ema_start=1, log_every=1, ckpt_every=2)
    windows = cls.windows_class(episodes(torch.Generator().manual_seed(0)), mcfg.horizon)
    return cls, mcfg, tcfg, windows, obs_of


def _obs(windows, obs_of):
    return obs_of(windows.batch(torch.tensor([0, 3, 5]), generator=torch.Generator().manual_seed(0)))


def test_every_registered_family_has_a_case():
    assert set(list_policies()) <= set(CASES), "add the new family's tiny episodes to CASES"


@pytest.mark.parametrize("name", sorted(CASES))
def test_registry_and_presets(name):
    cls = get_policy_class(name)
    assert cls.name == name and cls.label
    for preset in ("smoke", "cpu", "paper"):
        mcfg, tcfg = cls.config_class.preset(preset, 16, 8)
        assert isinstance(mcfg, cls.config_class) and isinstance(tcfg, cls.train_config_class)
        assert tcfg.lr_at(0) > 0
    with pytest.raises(ConfigError, match="unknown"):
        cls.config_class.preset("huge")


@pytest.mark.parametrize("name", sorted(CASES))
def test_loss_keys_finite_and_action_shapes(name):
    cls, mcfg, _, windows, obs_of = _setup(name)
    torch.manual_seed(0)
    pol = cls(mcfg)
    batch = windows.batch(torch.arange(4), generator=torch.Generator().manual_seed(0))
    with pytest.raises(RuntimeError, match="fit_normalizer"):
        pol.compute_loss(batch)
    pol.fit_normalizer(windows)
    pol.update_ema(0.0)
    losses = pol.compute_loss(batch, generator=torch.Generator().manual_seed(0))
    assert "loss" in losses and losses["loss"].dim() == 0
    assert all(torch.isfinite(v).all() for v in losses.values())
    losses["loss"].backward()
    assert any(p.grad is not None for p in pol.trainable_parameters())
    a = pol.eval().predict_action(_obs(windows, obs_of), generator=torch.Generator().manual_seed(0))
    assert a.shape == (3, mcfg.horizon, mcfg.action_dim) and torch.isfinite(a).all()


@pytest.mark.parametrize("name", sorted(CASES))
def test_save_load_round_trip_and_resume_are_exact(name, tmp_path):
    cls, mcfg, tcfg, windows, obs_of = _setup(name)
    torch.manual_seed(0)
    full = cls(mcfg)
    r_full = train_policy(full, windows, tcfg, tmp_path / "full", progress=False, meta={"who": "test"})
    assert r_full.steps == tcfg.steps and r_full.checkpoint.name == f"step_{tcfg.steps:08d}"
    # round trip: same state (weights, EMA, normaliser statistics), same actions, no refit needed
    loaded, conf = load_policy(tmp_path / "full", kind=name)
    assert type(loaded) is cls and conf["run_config"]["kind"] == name
    assert read_meta(tmp_path / "full") == {"who": "test"}
    want, got = full.state_dict(), loaded.state_dict()
    assert want.keys() == got.keys() and all(torch.equal(want[k], got[k]) for k in want)
    norm_keys = [k for k in want if "norm" in k or k == "fitted"]
    assert norm_keys and any(not torch.equal(want[k], torch.zeros_like(want[k])) for k in norm_keys)
    obs = _obs(windows, obs_of)
    a = full.predict_action(obs, generator=torch.Generator().manual_seed(1))
    b = loaded.predict_action(obs, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    # resume: half the steps, then a fresh (differently initialised) policy resumes to the end: bitwise equal
    torch.manual_seed(0)
    r_half = train_policy(
        cls(mcfg), windows, tcfg.replace(steps=tcfg.steps // 2), tmp_path / "half", progress=False
    )
    torch.manual_seed(123)
    resumed = cls(mcfg)
    r_res = train_policy(resumed, windows, tcfg, tmp_path / "half", progress=False)
    got = resumed.state_dict()
    assert all(torch.equal(want[k], got[k]) for k in want)
    assert r_res.history == r_full.history
    # the optimisation time is counted over the resume: the half run's seconds plus the rest
    from dlp3d.core.train.checkpoint import find_resume_checkpoint, load_checkpoint

    last = load_checkpoint(find_resume_checkpoint(tmp_path / "half" / "checkpoints")).trainer_state
    assert r_full.train_seconds > 0 and r_res.train_seconds > r_half.train_seconds > 0
    assert last["train_seconds"] == r_res.train_seconds
    # another family's loader refuses the checkpoint with the suite's message
    other = next((n for n in list_policies() if n != name), None)
    if other is not None:
        with pytest.raises(CorruptFileError, match=f"not '{other}'"):
            load_policy(tmp_path / "full", kind=other)


def test_every_method_names_a_registered_family():
    from dlp3d.policy.methods import POLICY_METHODS

    for m in POLICY_METHODS.values():
        assert get_policy_class(m.policy).name == m.policy


def test_core_policies_import_nothing_above_core():
    import subprocess
    import sys

    code = (
        "import sys, dlp3d.core.policies; "
        "bad = [m for m in sys.modules if m.startswith(('dlp3d.policy', 'dlp3d.baselines', 'dlp3d.eval'))]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_load_policy_refuses_a_checkpoint_of_no_registered_family(tmp_path):
    from dlp3d.core.train.checkpoint import save_checkpoint

    opt = {"state": {}, "param_groups": []}
    save_checkpoint(tmp_path / "checkpoints", 1, {"w": torch.zeros(1)}, opt, {}, {"kind": "3d-dlp-vc"})
    with pytest.raises(CorruptFileError, match="registered policy families"):
        load_policy(tmp_path)


@pytest.mark.parametrize("name", sorted(CASES))
def test_training_options_and_action_fit_are_shared(name):
    """Every family trains with the shared options (schedule, held-out demos, checkpoint choice) and has the
    shared offline check: ``action_fit`` with the same keys, seeded, a ratio to the mean action's error."""
    from dlp3d.core.policies import BasePolicyTrainConfig

    cls, mcfg, tcfg, windows, _ = _setup(name)
    assert isinstance(tcfg, BasePolicyTrainConfig)
    cfg = tcfg.replace(lr_schedule="cosine", warmup_steps=2, lr_min=0.0)
    assert cfg.lr_at(0) < cfg.lr_at(1) and cfg.lr_at(cfg.steps) == pytest.approx(0.0)
    torch.manual_seed(0)
    pol = cls(mcfg)
    pol.fit_normalizer(windows)
    pol.update_ema(0.0)
    fit = pol.eval().action_fit(windows)
    keys = {"n_windows", "action_l1", "mean_action_l1", "ratio", "per_dim_l1", "gripper_sign_agreement"}
    assert set(fit) == keys and fit == pol.action_fit(windows)
    assert fit["n_windows"] == len(windows) and len(fit["per_dim_l1"]) == mcfg.action_dim
    assert fit["ratio"] == pytest.approx(fit["action_l1"] / fit["mean_action_l1"])


def test_checkpoint_choice_by_heldout_fit_keeps_and_returns_the_best_checkpoint(tmp_path):
    """``checkpoint_choice='heldout'``: the checkpoint with the lowest held-out action-fit ratio is kept in
    <run>/best/, loaded into the policy at the end and named in ``choice``; resuming gives the same choice."""
    cls, mcfg, tcfg, windows, _ = _setup("ec-diffuser")
    held = cls.windows_class(_token_episodes(torch.Generator().manual_seed(9)), mcfg.horizon)
    cfg = tcfg.replace(steps=6, ckpt_every=2, heldout_demos=1, checkpoint_choice="heldout")
    torch.manual_seed(0)
    pol = cls(mcfg)
    res = train_policy(pol, windows, cfg, tmp_path / "run", progress=False, heldout=held)
    curve = {h["step"]: h["heldout_ratio"] for h in res.history if "heldout_ratio" in h}
    assert sorted(curve) == [2, 4, 6]
    best = min(curve, key=lambda s: (curve[s], s))
    assert res.choice == {"rule": "heldout", "step": best, "heldout_ratio": curve[best], "last_step": 6}
    assert res.checkpoint == tmp_path / "run" / "best" / "checkpoints" / f"step_{best:08d}"
    saved = load_policy(res.checkpoint)[0].state_dict()
    assert all(torch.equal(saved[k], v) for k, v in pol.state_dict().items())  # the policy holds the best
    # the default keeps the last weights; a resumed run (nothing left to train) makes the same choice
    again = train_policy(cls(mcfg), windows, cfg, tmp_path / "run", progress=False, heldout=held)
    assert again.choice == res.choice and again.checkpoint == res.checkpoint
    with pytest.raises(ConfigError, match="needs held-out demos"):
        tcfg.replace(checkpoint_choice="heldout").validate()
    assert tcfg.hash() == tcfg.replace(checkpoint_choice="last").hash()  # the default keeps old hashes


@pytest.mark.parametrize("name", list_policies())
def test_data_fields_are_fields_the_data_sets(name):
    """``config_class.data_fields`` names real fields; the protocol's drift checks leave exactly those out."""
    from dataclasses import fields

    from dlp3d.eval.protocols.policy import data_fields
    from dlp3d.policy.methods import POLICY_METHODS

    cls = get_policy_class(name)
    declared = cls.config_class.data_fields
    assert isinstance(declared, frozenset) and declared
    assert declared <= {f.name for f in fields(cls.config_class)}
    for method in (m for m, spec in POLICY_METHODS.items() if spec.policy == name):
        assert data_fields(method) == {f"policy.{k}" for k in declared}
    assert {f"policy.{k}" for k in declared} <= data_fields("a-method-this-checkout-lacks")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_compiled_training_matches_eager_and_leaves_an_eager_policy(name, tmp_path):
    """``train.compile=true``: the same losses as eager training up to rounding, the same checkpoint layout,
    an eager policy afterwards, and a bitwise resume (the compiled kernels are deterministic)."""
    if not any(shutil.which(c) for c in ("g++", "c++", "clang++")):
        pytest.skip("torch.compile on CPU needs a C++ compiler")
    cls, mcfg, tcfg, windows, _ = _setup(name)
    assert cls.compile_modules, f"{name}: name the training networks in compile_modules"
    ctcfg = tcfg.replace(compile=True)
    assert ctcfg.hash() != tcfg.hash()  # a compiled run is its own config; eager hashes are unchanged
    torch.manual_seed(0)
    eager = cls(mcfg)
    r_eager = train_policy(eager, windows, tcfg, tmp_path / "eager", progress=False)
    torch.manual_seed(0)
    comp = cls(mcfg)
    r_comp = train_policy(comp, windows, ctcfg, tmp_path / "compiled", progress=False)
    assert [h["step"] for h in r_comp.history] == [h["step"] for h in r_eager.history]
    for he, hc in zip(r_eager.history, r_comp.history):
        assert hc["loss"] == pytest.approx(he["loss"], rel=1e-4, abs=1e-6)
    want, got = eager.state_dict(), comp.state_dict()
    assert want.keys() == got.keys()
    # an Adam step moves a weight by at most about lr, whatever rounding does to a near-zero gradient
    atol = tcfg.lr * tcfg.steps
    assert all(torch.allclose(want[k].float(), got[k].float(), rtol=0, atol=atol) for k in want)
    assert all(getattr(comp, m)._compiled_call_impl is None for m in cls.compile_modules)
    torch.manual_seed(0)
    train_policy(cls(mcfg), windows, ctcfg.replace(steps=2), tmp_path / "half", progress=False)
    resumed = cls(mcfg)
    train_policy(resumed, windows, ctcfg, tmp_path / "half", progress=False)
    assert all(torch.equal(got[k], v) for k, v in resumed.state_dict().items())


def test_compiled_training_refuses_clearly_without_a_compiler(tmp_path, monkeypatch):
    import dlp3d.core.policies.trainer as trainer

    cls, mcfg, tcfg, windows, _ = _setup("ec-diffuser")
    monkeypatch.setattr(trainer.shutil, "which", lambda _name: None)
    with pytest.raises(RuntimeError, match="needs a C\\+\\+ compiler.*compile=false"):
        train_policy(cls(mcfg), windows, tcfg.replace(compile=True), tmp_path, progress=False)
    assert not (tmp_path / "checkpoints").exists() or not any((tmp_path / "checkpoints").iterdir())
