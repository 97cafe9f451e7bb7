"""EC-Diffuser: equivariance over particles, exact inpainting, language masking, overfit, checkpoints."""

import pytest
import torch

from dlp3d.core.config import ConfigError
from dlp3d.core.io import CorruptFileError
from dlp3d.policy.ec_diffuser import (
    ECDiffuserConfig,
    ECDiffuserPolicy,
    PINTDenoiser,
    PolicyTrainConfig,
    WindowSampler,
    action_fit,
    cosine_beta_schedule,
    get_policy_preset,
    horizon_for_task,
    load_policy,
    train_policy,
)


def _cfg(**kw):
    base = dict(
        particle_dim=12,
        action_dim=7,
        proprio_dim=10,
        bg_dim=2,
        horizon=6,
        n_exe_steps=3,
        hidden_dim=32,
        n_layers=2,
        n_heads=4,
    )
    base.update(kw)
    return ECDiffuserConfig(**base)


def _window(b=2, h=6, m=5, g=None):
    g = g or torch.Generator().manual_seed(1)
    return {
        "action": torch.randn(b, h, 7, generator=g),
        "proprio": torch.randn(b, h, 10, generator=g),
        "bg": torch.randn(b, h, 2, generator=g),
        "particles": torch.randn(b, h, m, 12, generator=g),
    }


def _randomise(module):
    # zero-initialised heads/modulations make outputs trivially symmetric; perturb every weight
    with torch.no_grad():
        for p in module.parameters():
            p.add_(0.1 * torch.randn_like(p))


def test_cosine_schedule_values():
    b = cosine_beta_schedule(5)
    assert b.shape == (5,) and torch.all(b > 0) and torch.all(b <= 0.999)
    ac = torch.cumprod(1 - b, 0)
    s = 0.008
    want = (
        torch.cos(torch.tensor((1 / 5 + s) / (1 + s) * torch.pi / 2, dtype=torch.float64)) ** 2
        / torch.cos(torch.tensor(s / (1 + s) * torch.pi / 2, dtype=torch.float64)) ** 2
    )
    assert torch.allclose(ac[0], want)
    assert ac[-1] < 1e-3  # the last step is (almost) pure noise


def test_denoiser_is_permutation_equivariant_over_particles():
    net = PINTDenoiser(_cfg()).eval()
    _randomise(net)
    x = _window(m=7)
    t = torch.tensor([0, 3])
    perm = torch.randperm(7)
    y = net(x, t)
    xp = dict(x, particles=x["particles"][:, :, perm])
    yp = net(xp, t)
    assert torch.allclose(yp["particles"], y["particles"][:, :, perm], atol=1e-5)
    for k in ("action", "proprio", "bg"):
        assert torch.allclose(yp[k], y[k], atol=1e-5)
    # and it is not trivially constant: changing one particle changes the action prediction
    x2 = dict(x, particles=x["particles"].clone())
    x2["particles"][:, :, 0] += 1.0
    assert not torch.allclose(net(x2, t)["action"], y["action"], atol=1e-4)


def test_block_broadcast_conditioning_equals_per_token_conditioning():
    # the timestep-major path ([B, H, S, D] tokens, one conditioning vector per timestep broadcast over its
    # S tokens) is the same function as the flat path with each token's unit gathered
    from dlp3d.policy.ec_diffuser.modeling_ec_diffuser import AdaLNZeroBlock

    torch.manual_seed(0)
    blk = AdaLNZeroBlock(16, 4, 2.0, 0.0).eval()
    _randomise(blk)
    b, h, s = 2, 3, 5
    x = torch.randn(b, h, s, 16)
    c = torch.randn(b, h, 16)
    index = torch.arange(h).repeat_interleave(s)
    flat = blk(x.reshape(b, h * s, 16), c, None, index)
    grouped = blk(x, c[:, :, None])
    assert grouped.shape == (b, h, s, 16)
    assert torch.allclose(grouped.reshape(b, h * s, 16), flat, atol=1e-6)
    # the conditioning is used: another vector for timestep 1 changes that timestep's tokens
    c2 = c.clone()
    c2[:, 1] += 1.0
    assert not torch.allclose(blk(x, c2[:, :, None])[:, 1], grouped[:, 1], atol=1e-4)


def test_language_padding_does_not_change_outputs():
    net = PINTDenoiser(_cfg(language_dim=16)).eval()
    _randomise(net)
    x = _window()
    t = torch.tensor([1, 4])
    g = torch.Generator().manual_seed(3)
    lang = torch.randn(2, 4, 16, generator=g)
    mask = torch.tensor([[True, True, True, False], [True, True, False, False]])
    y = net(x, t, lang, mask)
    # change the padded positions' content and add more padding: outputs must be identical
    lang2 = torch.cat([lang, torch.randn(2, 3, 16, generator=g)], 1)
    lang2[0, 3] = 100.0
    lang2[1, 2:] = -50.0
    mask2 = torch.cat([mask, torch.zeros(2, 3, dtype=torch.bool)], 1)
    y2 = net(x, t, lang2, mask2)
    for k in y:
        assert torch.allclose(y[k], y2[k], atol=1e-5), k
    # a real (unmasked) token does change the output
    lang3 = lang.clone()
    lang3[0, 0] += 2.0
    assert not torch.allclose(net(x, t, lang3, mask)["action"][0], y["action"][0], atol=1e-4)
    with pytest.raises(ValueError, match="language conditioned"):
        net(x, t)


def test_language_policy_without_language_tokens_equals_all_padding():
    # L = 0 instruction tokens: the language unit is still there (conditioned on the time embedding only),
    # and the outputs are those of an instruction that is all padding
    net = PINTDenoiser(_cfg(language_dim=16)).eval()
    _randomise(net)
    x = _window()
    t = torch.tensor([1, 4])
    empty = net(x, t, torch.zeros(2, 0, 16), torch.zeros(2, 0, dtype=torch.bool))
    padded = net(x, t, torch.randn(2, 3, 16), torch.zeros(2, 3, dtype=torch.bool))
    for k in empty:
        assert empty[k].shape == x[k].shape
        assert torch.allclose(empty[k], padded[k], atol=1e-5), k


def _fitted_policy(cfg, m=5):
    pol = ECDiffuserPolicy(cfg)
    eps = [
        {k: v[0] for k, v in _window(b=1, h=20, m=m, g=torch.Generator().manual_seed(i)).items()}
        for i in range(3)
    ]
    pol.normalizer.fit(eps)
    _randomise(pol.denoiser)
    pol.update_ema(0.0)
    return pol.eval()


def test_inpainting_keeps_the_observation_exact():
    pol = _fitted_policy(_cfg())
    g = torch.Generator().manual_seed(5)
    obs = {
        "particles": torch.randn(3, 5, 12, generator=g) * 0.3 + 0.1,
        "proprio": torch.randn(3, 10, generator=g),
        "bg": torch.randn(3, 2, generator=g),
    }
    plan = pol.plan(obs, generator=g)
    assert plan.actions.shape == (3, 6, 7) and plan.particles.shape == (3, 6, 5, 12)
    assert torch.allclose(plan.particles[:, 0], obs["particles"], atol=1e-5)
    assert torch.allclose(plan.proprio[:, 0], obs["proprio"], atol=1e-5)
    assert torch.allclose(plan.bg[:, 0], obs["bg"], atol=1e-5)
    # the future is generated, not copied
    assert not torch.allclose(plan.particles[:, 1], obs["particles"], atol=1e-3)
    # determinism under a seed
    p1 = pol.plan(obs, generator=torch.Generator().manual_seed(9))
    p2 = pol.plan(obs, generator=torch.Generator().manual_seed(9))
    assert torch.equal(p1.actions, p2.actions)


def test_loss_weights_and_shapes():
    pol = _fitted_policy(_cfg(action_weight=50.0))
    w = pol.loss_weights(pol.normalizer.normalize_all(_window()))
    assert torch.all(w["action"] == 50.0)
    assert torch.all(w["particles"][:, 0] == 0) and torch.all(w["particles"][:, 1:] == 1)
    out = pol.compute_loss(_window(), generator=torch.Generator().manual_seed(0))
    assert out["loss"].ndim == 0 and torch.isfinite(out["loss"])
    assert {"l1_action", "l1_particles", "l1_proprio", "l1_bg"} <= set(out)
    bad = _window()
    bad["particles"] = bad["particles"][..., :10]
    with pytest.raises(ValueError, match="particles"):
        pol.compute_loss(bad)


def _demos(n=3, t=24, m=4, seed=0):
    """Demos whose actions are a deterministic function of the scene: move toward particle 0."""
    g = torch.Generator().manual_seed(seed)
    eps = []
    for _ in range(n):
        target = torch.rand(3, generator=g) * 2 - 1
        eef = torch.rand(3, generator=g) * 2 - 1
        parts, prop, acts = [], [], []
        others = torch.randn(m - 1, 12, generator=g)
        for _k in range(t):
            a = torch.zeros(7)
            a[:3] = (target - eef).clamp(-0.2, 0.2) * 5
            a[6] = 1.0 if (target - eef).norm() < 0.1 else -1.0
            p0 = torch.cat([target, torch.full((3,), 0.2), torch.zeros(1), torch.ones(1), torch.zeros(4)])
            parts.append(torch.cat([p0[None], others], 0))
            prop.append(torch.cat([eef, torch.tensor([1.0, 0, 0, 0, 1, 0]), a[6:7]]))
            acts.append(a)
            eef = eef + a[:3] * 0.04
        eps.append(
            {"particles": torch.stack(parts), "proprio": torch.stack(prop), "action": torch.stack(acts)}
        )
    return eps


@pytest.mark.slow
def test_tiny_overfit_reproduces_demo_actions(tmp_path):
    torch.manual_seed(0)
    eps = _demos()
    cfg = _cfg(bg_dim=0, horizon=4, n_exe_steps=2, hidden_dim=64, n_layers=2, n_heads=4)
    windows = WindowSampler(eps, cfg.horizon)
    pol = ECDiffuserPolicy(cfg)
    untrained = ECDiffuserPolicy(cfg).eval()
    untrained.normalizer.fit(windows.episodes())
    tcfg = PolicyTrainConfig(
        batch_size=16, lr=2e-3, steps=250, ema_start=10**9, log_every=50, ckpt_every=250, seed=0
    )
    res = train_policy(pol, windows, tcfg, tmp_path / "ckpt", progress=False)
    assert res.history[-1]["loss"] < 0.5 * res.history[0]["loss"]
    pol.eval()
    errs, base = [], []
    all_a = torch.cat([e["action"] for e in eps])
    for e in eps:
        idx = torch.arange(0, 20, 3)
        obs = {"particles": e["particles"][idx], "proprio": e["proprio"][idx]}
        plan = pol.plan(obs, generator=torch.Generator().manual_seed(0))
        want = torch.stack([e["action"][i : i + 2] for i in idx.tolist()])
        errs.append((plan.actions[:, :2] - want).abs().mean())
        base.append((all_a.mean(0) - want).abs().mean())
    err, baseline = torch.stack(errs).mean(), torch.stack(base).mean()
    assert err < 0.25 * baseline, (err, baseline)
    # the offline check used by the policy protocol says the same; an untrained policy does not fit
    fit, before = action_fit(pol, windows, n_windows=40), action_fit(untrained, windows, n_windows=40)
    assert fit["ratio"] < 0.3 and fit["gripper_sign_agreement"] > 0.9, fit
    assert before["ratio"] > 0.8 and fit["mean_action_l1"] == pytest.approx(before["mean_action_l1"])
    assert len(fit["per_dim_l1"]) == 7 and fit["n_windows"] == 40
    # the checkpoint reloads to the same plans
    pol2, conf = load_policy(tmp_path / "ckpt")
    obs = {"particles": eps[0]["particles"][:2], "proprio": eps[0]["proprio"][:2]}
    a = pol.plan(obs, generator=torch.Generator().manual_seed(1)).actions
    b = pol2.plan(obs, generator=torch.Generator().manual_seed(1)).actions
    assert torch.allclose(a, b, atol=1e-6)
    assert conf["run_config"]["model"]["horizon"] == 4 and conf["run_config"]["kind"] == "ec-diffuser"


def test_resume_matches_uninterrupted_run_and_detects_corruption(tmp_path):
    eps = _demos(n=2, t=10)
    cfg = _cfg(bg_dim=0, horizon=4, n_exe_steps=2, hidden_dim=16, n_layers=1, n_heads=2)
    w = WindowSampler(eps, cfg.horizon)
    full = PolicyTrainConfig(batch_size=4, lr=1e-3, steps=6, ema_start=2, log_every=2, ckpt_every=3)
    torch.manual_seed(0)
    p_full = ECDiffuserPolicy(cfg)
    train_policy(p_full, w, full, tmp_path / "a", progress=False)
    torch.manual_seed(0)
    p_half = ECDiffuserPolicy(cfg)
    train_policy(p_half, w, full.replace(steps=3), tmp_path / "b", progress=False)
    torch.manual_seed(123)  # a different init: resume must overwrite it from the checkpoint
    p_res = ECDiffuserPolicy(cfg)
    train_policy(p_res, w, full, tmp_path / "b", progress=False)
    for (k, a), b in zip(p_full.state_dict().items(), p_res.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6), k
    last = tmp_path / "b" / "checkpoints" / "step_00000006"
    assert last.is_dir()
    with open(last / "model.safetensors", "r+b") as f:
        f.seek(200)
        f.write(b"\x00\x01\x02")
    with pytest.raises(CorruptFileError, match="SHA-256"):
        load_policy(last)


def test_presets_and_horizons():
    assert horizon_for_task("stack") == (16, 8)
    assert horizon_for_task("square") == (24, 6)
    assert horizon_for_task("kitchen") == (32, 8)
    m, t = get_policy_preset("paper", "stack")
    assert (m.n_layers, m.n_heads, m.hidden_dim, m.diffusion_steps, m.horizon, m.n_exe_steps) == (
        6,
        8,
        256,
        5,
        16,
        8,
    )
    assert (t.batch_size, t.lr, t.ema_decay) == (512, 1e-4, 0.995)
    assert get_policy_preset("cpu", "threading")[0].horizon == 24
    with pytest.raises(ConfigError, match="preset"):
        get_policy_preset("huge")
    with pytest.raises(ConfigError, match="n_exe_steps"):
        ECDiffuserConfig(horizon=4, n_exe_steps=8).validate()


def test_lr_schedule_values():
    from dlp3d.policy.ec_diffuser import lr_at

    cfg = PolicyTrainConfig(
        lr=1e-3, steps=110, warmup_steps=10, lr_schedule="cosine", lr_min=1e-5, ema_start=0
    )
    assert lr_at(cfg, 0) == pytest.approx(1e-4)  # warm-up: lr * (step + 1) / warmup_steps
    assert lr_at(cfg, 4) == pytest.approx(5e-4)
    assert lr_at(cfg, 9) == pytest.approx(1e-3)
    assert lr_at(cfg, 10) == pytest.approx(1e-3)  # cosine from lr ...
    assert lr_at(cfg, 60) == pytest.approx(1e-5 + 0.5 * (1e-3 - 1e-5))  # ... half way: the midpoint
    assert lr_at(cfg, 110) == pytest.approx(1e-5)  # ... to lr_min at the last step
    const = PolicyTrainConfig(lr=3e-4, steps=50)
    assert {lr_at(const, s) for s in (0, 25, 49)} == {3e-4}  # the presets' schedule: unchanged
    with pytest.raises(ConfigError, match="lr_schedule"):
        PolicyTrainConfig(lr_schedule="linear").validate()


def test_new_training_fields_keep_the_presets_hashes():
    """Fields added with their ``compat`` value (constant lr, no warm-up, no held-out demos, every slot's
    action weighted) leave the hashes, so existing policy folders and result files stay valid."""
    import json
    from pathlib import Path

    rec = json.loads(
        (Path(__file__).parents[2] / "leaderboard/results/policy/cpu/stack/3d-dlp/seed42.json").read_text()
    )
    m = ECDiffuserConfig.from_dict(rec["config"]["policy"])
    t = PolicyTrainConfig.from_dict(rec["config"]["train"])
    assert (m.action_weight_slots, t.lr_schedule, t.warmup_steps, t.heldout_demos) == (
        "all",
        "constant",
        0,
        0,
    )
    assert f"{m.hash()}-{t.hash()}" == rec["config_hash"]


def test_first_slot_action_weight():
    pol = _fitted_policy(_cfg(action_weight=50.0, action_weight_slots="first"))
    w = pol.loss_weights(pol.normalizer.normalize_all(_window()))["action"]
    assert torch.all(w[:, 0] == 50.0) and torch.all(w[:, 1:] == 1.0)
    with pytest.raises(ConfigError, match="action_weight_slots"):
        _cfg(action_weight_slots="last").validate()


@pytest.mark.slow
def test_resume_with_schedule_ema_and_heldout_fit_matches_uninterrupted(tmp_path):
    """Warm-up + cosine, EMA and the held-out action fit at every checkpoint: a run resumed from its
    half-way checkpoint ends with the same weights (live and EMA) and the same history."""
    eps = _demos(n=3, t=10)
    cfg = _cfg(bg_dim=0, horizon=4, n_exe_steps=2, hidden_dim=16, n_layers=1, n_heads=2)
    w, held = WindowSampler(eps[:2], cfg.horizon), WindowSampler(eps[2:], cfg.horizon)
    full = PolicyTrainConfig(
        batch_size=4,
        lr=1e-3,
        steps=8,
        warmup_steps=3,
        lr_schedule="cosine",
        lr_min=1e-5,
        ema_decay=0.9,
        ema_start=2,
        log_every=2,
        ckpt_every=4,
    )
    torch.manual_seed(0)
    p_full = ECDiffuserPolicy(cfg)
    r_full = train_policy(p_full, w, full, tmp_path / "a", progress=False, heldout=held)
    torch.manual_seed(0)
    p_half = ECDiffuserPolicy(cfg)
    train_policy(p_half, w, full.replace(steps=4), tmp_path / "b", progress=False, heldout=held)
    torch.manual_seed(7)
    p_res = ECDiffuserPolicy(cfg)
    r_res = train_policy(p_res, w, full, tmp_path / "b", progress=False, heldout=held)
    for (k, a), b in zip(p_full.state_dict().items(), p_res.state_dict().values()):
        assert torch.equal(a, b), k
    assert not torch.equal(p_full.ema.heads["action"].weight, p_full.denoiser.heads["action"].weight)
    assert r_full.history == r_res.history
    fits = [h for h in r_full.history if "heldout_ratio" in h]
    assert [h["step"] for h in fits] == [4, 8]
    # the EMA weights are in the checkpoint: the reloaded policy plans like the trained one
    pol2, _ = load_policy(tmp_path / "a")
    obs = {"particles": eps[2]["particles"][:2], "proprio": eps[2]["proprio"][:2]}
    a = p_full.eval().plan(obs, generator=torch.Generator().manual_seed(1)).actions
    b = pol2.plan(obs, generator=torch.Generator().manual_seed(1)).actions
    assert torch.equal(a, b)
