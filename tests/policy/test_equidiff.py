"""EquiDiff: exact C4 equivariance of the group convolutions, the encoder and the noise prediction."""

import pytest
import torch

from dlp3d.baselines.equidiff import (
    C4GroupConv3d,
    C4LiftingConv3d,
    C4VoxelEncoder,
    EquiDiffConfig,
    EquiDiffPolicy,
    EquiDiffTrainConfig,
    VoxelWindows,
    rot_z,
    rotate_xy,
)
from dlp3d.core.policies import load_policy, train_policy


def _roll_field(f, k):
    """Expected action of r^k on a regular field [B, C*4, D, H, W]: rotate space, shift orientations."""
    b, c4 = f.shape[:2]
    g = f.view(b, c4 // 4, 4, *f.shape[2:])
    return rot_z(torch.roll(g, k, dims=2), k).reshape(f.shape)


def test_rot_z_is_plus_90_degrees_about_z():
    n = 8
    x = torch.zeros(1, 1, n, n, n)
    x[0, 0, 2, 4, 7] = 1.0  # z index 2, at y ~ centre, x = max: a point on +x
    y = rot_z(x)
    (z, h, w) = torch.nonzero(y[0, 0])[0].tolist()
    assert z == 2 and h == 7 and w == 3  # moved to +y, x ~ centre: (x, y) -> (-y, x)
    v = torch.tensor([[1.0, 0.0, 5.0]])
    assert torch.equal(rotate_xy(v, 1, ((0, 1),)), torch.tensor([[0.0, 1.0, 5.0]]))
    assert torch.equal(rotate_xy(v, 4, ((0, 1),)), v)


def test_lifting_and_group_convs_are_equivariant():
    torch.manual_seed(0)
    lift, gc = C4LiftingConv3d(3, 2), C4GroupConv3d(2, 3)
    x = torch.rand(2, 3, 6, 8, 8)
    f = lift(x)
    for k in range(1, 4):
        assert torch.allclose(lift(rot_z(x, k)), _roll_field(f, k), atol=1e-5)
        assert torch.allclose(gc(_roll_field(f, k)), _roll_field(gc(f), k), atol=1e-5)
    # not invariant: the orientations carry different responses
    assert not torch.allclose(f.view(2, 2, 4, 6, 8, 8)[:, :, 0], f.view(2, 2, 4, 6, 8, 8)[:, :, 1], atol=1e-3)


def test_encoder_features_shift_cyclically_and_pool_to_invariants():
    torch.manual_seed(0)
    cfg = EquiDiffConfig(enc_fields=[2, 4, 4])
    enc = C4VoxelEncoder(cfg).eval()
    x = torch.rand(2, 3, 8, 8, 8)
    f = enc(x)
    assert f.shape == (2, 4, 4)
    for k in range(1, 4):
        fk = enc(rot_z(x, k))
        assert torch.allclose(fk, torch.roll(f, k, dims=-1), atol=1e-5)
        # orientation-pooled features are invariant
        assert torch.allclose(fk.max(-1).values, f.max(-1).values, atol=1e-5)
    with pytest.raises(ValueError, match="divisible"):
        enc(torch.rand(1, 3, 8, 6, 6))


def test_noise_prediction_and_plans_are_equivariant():
    torch.manual_seed(0)
    cfg = EquiDiffConfig(
        enc_fields=[2, 4],
        hidden=16,
        cond_dim=16,
        n_blocks=1,
        diffusion_steps=4,
        horizon=4,
        n_exe_steps=2,
        rotation_center_xy=[0.1, -0.2],
    )
    pol = EquiDiffPolicy(cfg).eval()
    action, proprio = torch.randn(50, 7), torch.randn(50, 10)
    voxels = torch.zeros(50, 3, 8, 8, 8, dtype=torch.uint8)
    pol.fit_normalizer(VoxelWindows([{"voxels": voxels, "proprio": proprio, "action": action}], horizon=4))
    pol.update_ema(0.0)
    vox = torch.rand(2, 3, 8, 8, 8)
    prop = torch.randn(2, 10)
    a = torch.randn(2, 4, 7)
    t = torch.tensor([0, 3])
    feat = pol.encoder(vox)
    pn = pol.proprio_norm.normalize(prop)
    eps = pol.predict_noise(a, t, feat, pn)
    for k in range(1, 4):
        prop_k = rotate_xy(prop - torch.tensor([0.1, -0.2] + [0.0] * 8), k, ((0, 1), (3, 4), (6, 7)))
        prop_k = prop_k + torch.tensor([0.1, -0.2] + [0.0] * 8)
        eps_k = pol.predict_noise(
            rotate_xy(a, k, ((0, 1), (3, 4))),
            t,
            pol.encoder(rot_z(vox, k)),
            pol.proprio_norm.normalize(prop_k),
        )
        assert torch.allclose(eps_k, rotate_xy(eps, k, ((0, 1), (3, 4))), atol=1e-4)
    plan = pol.plan(vox, prop, generator=torch.Generator().manual_seed(0))
    assert plan.shape == (2, 4, 7) and torch.isfinite(plan).all()
    # not trivially zero / invariant
    assert eps.abs().sum() > 0
    assert not torch.allclose(pol.predict_noise(a, t, pol.encoder(rot_z(vox)), pn), eps, atol=1e-4)


def test_tiny_training_and_reload(tmp_path):
    torch.manual_seed(0)
    eps = [
        {
            "voxels": (torch.rand(6, 3, 8, 8, 8) * 255).to(torch.uint8),
            "proprio": torch.randn(6, 10),
            "action": torch.randn(6, 7),
        }
        for _ in range(2)
    ]
    data = VoxelWindows(eps, horizon=4)
    assert len(data) == 12 and data.batch(torch.tensor([5]))["action"].shape == (1, 4, 7)
    # edge padding: the last frame's window repeats its action
    assert torch.equal(data.batch(torch.tensor([5]))["action"][0, 3], eps[0]["action"][5])
    cfg = EquiDiffConfig(
        enc_fields=[2, 4], hidden=16, cond_dim=16, n_blocks=1, diffusion_steps=5, horizon=4, n_exe_steps=2
    )
    tcfg = EquiDiffTrainConfig(batch_size=4, lr=1e-3, steps=6, ema_start=2, log_every=2, ckpt_every=3)
    pol = EquiDiffPolicy(cfg)
    res = train_policy(pol, data, tcfg, tmp_path / "run", progress=False)
    assert res.steps == 6 and res.checkpoint.name == "step_00000006"
    pol2, meta = load_policy(tmp_path / "run", kind="equidiff")
    b = data.batch(torch.tensor([0, 7]))
    a1 = pol.plan(b["voxels"], b["proprio"], generator=torch.Generator().manual_seed(0))
    a2 = pol2.plan(b["voxels"], b["proprio"], generator=torch.Generator().manual_seed(0))
    assert torch.allclose(a1, a2, atol=1e-5) and torch.isfinite(a1).all()
    assert meta["run_config"]["kind"] == "equidiff"


def _tiny_voxel_data(n_eps=3, t=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [
        {
            "voxels": (torch.rand(t, 3, 8, 8, 8, generator=g) * 255).to(torch.uint8),
            "proprio": torch.randn(t, 10, generator=g),
            "action": torch.randn(t, 7, generator=g),
        }
        for _ in range(n_eps)
    ]


def test_action_fit_is_the_shared_definition_and_is_logged_on_heldout_windows(tmp_path):
    """EquiDiff's action_fit: plans from each sample's voxels + proprio, errors in its normalised units, the
    windows' mean action as the reference (checked by hand below); the trainer logs it on held-out windows
    at every checkpoint, as for EC-Diffuser."""
    torch.manual_seed(0)
    cfg = EquiDiffConfig(
        enc_fields=[2, 4], hidden=16, cond_dim=16, n_blocks=1, diffusion_steps=5, horizon=4, n_exe_steps=2
    )
    train, held = VoxelWindows(_tiny_voxel_data(), 4), VoxelWindows(_tiny_voxel_data(1, seed=1), 4)
    tcfg = EquiDiffTrainConfig(
        batch_size=4, lr=1e-3, steps=6, ema_start=2, log_every=2, ckpt_every=3,
        lr_schedule="cosine", warmup_steps=2, heldout_demos=1, checkpoint_choice="heldout",
    )  # fmt: skip
    pol = EquiDiffPolicy(cfg)
    res = train_policy(pol, train, tcfg, tmp_path / "run", progress=False, heldout=held)
    ratios = [h["heldout_ratio"] for h in res.history if "heldout_ratio" in h]
    assert len(ratios) == 2 and all(r > 0 for r in ratios)  # steps 3 and 6
    assert res.choice["rule"] == "heldout"
    fit = pol.action_fit(held)
    assert fit == pol.action_fit(held)  # seeded: the same windows, the same sampling noise
    assert fit["n_windows"] == len(held) == 6 and len(fit["per_dim_l1"]) == 7
    # by hand: the same seeded draw and plans, then the L1s in the normaliser's units
    g = torch.Generator().manual_seed(0)
    pick = torch.randperm(len(held), generator=g)[:6]
    b = held.batch(pick)
    planned = pol.plan(b["voxels"], b["proprio"], generator=g)[:, :2]
    norm = pol.action_norm.normalize
    want = norm(b["action"][:, :2])
    ref = norm(held.all_actions().mean(0).expand_as(b["action"][:, :2]))
    l1, base = (norm(planned) - want).abs().mean(), (ref - want).abs().mean()
    assert fit["action_l1"] == pytest.approx(float(l1), rel=1e-6)
    assert fit["ratio"] == pytest.approx(float(l1 / base), rel=1e-6)


def test_equidiff_train_config_shares_the_policy_schedule_and_checks():
    """The schedule fields are the shared ones (EC-Diffuser's lr_at at the same settings), with the same
    checks (the presets' hashes, pinned in tests/eval/test_policy_hashes.py, are unchanged where the preset
    does not set them: the fields carry their compat values)."""
    from dlp3d.policy.ec_diffuser import PolicyTrainConfig

    kw = dict(lr=1e-3, steps=100, lr_schedule="cosine", warmup_steps=10, lr_min=1e-5)
    eq, ec = EquiDiffTrainConfig(**kw), PolicyTrainConfig(**kw)
    assert [eq.lr_at(s) for s in (0, 5, 10, 55, 99)] == [ec.lr_at(s) for s in (0, 5, 10, 55, 99)]
    assert eq.lr_at(0) == pytest.approx(1e-4) and eq.lr_at(10) == pytest.approx(1e-3)
    with pytest.raises(Exception, match="EquiDiffTrainConfig.checkpoint_choice='heldout' needs held-out"):
        EquiDiffTrainConfig(checkpoint_choice="heldout").validate()
    with pytest.raises(Exception, match="EquiDiffTrainConfig.lr_schedule"):
        EquiDiffTrainConfig(lr_schedule="linear").validate()
