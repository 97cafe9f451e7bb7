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
