"""3D-DLP-V/-VC equations against hand-computed values on tiny tensors."""

import math

import pytest
import torch

from dlp3d.core.models.common.blocks import beta_from_logit, logit
from dlp3d.core.models.common.kl import kl_beta, kl_gaussian
from dlp3d.core.models.voxel.compositing import composite_occ, composite_rgb, composite_rgb_from_sums
from dlp3d.core.models.voxel.config import DLP3DVoxelConfig
from dlp3d.core.models.voxel.decoder import BackgroundDecoder, ParticleDecoder
from dlp3d.core.models.voxel.losses import chroma, kl_terms, occ_recon_loss, rgb_recon_loss, soft_dice
from dlp3d.core.models.voxel.model import DLP3DVoxel


def test_rgb_compositing_hand_values():
    # two particles, one voxel (spatial 1x1x1): alpha 0.6 / 0.8, z_t 1 / 0.5 -> a_bar 0.6 / 0.4
    alpha = torch.tensor([0.6, 0.8]).reshape(1, 2, 1, 1, 1, 1)
    rgb = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).reshape(1, 2, 3, 1, 1, 1)
    z_t = torch.tensor([[1.0, 0.5]])
    bg = torch.tensor([0.2, 0.2, 0.2]).reshape(1, 3, 1, 1, 1)
    x_hat, m_bg, w = composite_rgb(alpha, rgb, z_t, bg)
    # sum a_bar = 1.0 -> m_bg = 0; w = 0.6, 0.4 -> c_obj = (0.6, 0, 0.4)
    assert torch.allclose(m_bg.flatten(), torch.tensor([0.0]), atol=1e-7)
    assert torch.allclose(w.flatten(), torch.tensor([0.6, 0.4]), atol=1e-6)
    assert torch.allclose(x_hat.flatten(), torch.tensor([0.6, 0.0, 0.4]), atol=1e-6)
    # half coverage: a_bar 0.3 / 0.2 -> m_bg 0.5, c_obj same, x = 0.5*bg + 0.5*c_obj
    x_hat, m_bg, _ = composite_rgb(alpha, rgb, z_t * 0.5, bg)
    assert torch.allclose(m_bg.flatten(), torch.tensor([0.5]), atol=1e-6)
    assert torch.allclose(x_hat.flatten(), torch.tensor([0.4, 0.1, 0.3]), atol=1e-6)
    # over-coverage clamps: sum 1.4*? -> min(1, .) = 1
    x_hat, m_bg, _ = composite_rgb(alpha, rgb, torch.tensor([[1.0, 1.0]]), bg)
    assert m_bg.item() == 0.0
    assert torch.allclose(x_hat.flatten(), torch.tensor([0.6 / 1.4, 0.0, 0.8 / 1.4]), atol=1e-6)


def test_rgb_compositing_empty_voxel_is_background():
    x_hat, m_bg = composite_rgb_from_sums(
        torch.zeros(1, 1, 2), torch.zeros(1, 3, 2), torch.full((1, 3, 2), 0.3)
    )
    assert torch.allclose(x_hat, torch.full((1, 3, 2), 0.3)) and torch.all(m_bg == 1)


def test_noisy_or_hand_values():
    prob = torch.tensor([0.5, 0.4]).reshape(1, 2, 1, 1)
    z_t = torch.tensor([[1.0, 0.5]])
    bg_logit = torch.tensor([logit(0.1)]).reshape(1, 1, 1)
    # pi_obj = 1 - (1 - .5)(1 - .2) = 0.6 ; pi_rec = 1 - (1 - 0.1)(1 - 0.6) = 0.64
    assert torch.allclose(composite_occ(prob, z_t, bg_logit).flatten(), torch.tensor([0.64]), atol=1e-6)
    # certain particle stays finite and saturates at ~1
    p = composite_occ(torch.ones(1, 1, 1, 1), torch.ones(1, 1), torch.full((1, 1, 1), -30.0))
    assert torch.isfinite(p).all() and p.item() > 0.999


def test_chroma_loss_hand_values():
    x = torch.tensor([0.9, 0.3, 0.3, 0.2, 0.2, 0.2]).reshape(1, 2, 3).transpose(1, 2).reshape(1, 3, 2, 1, 1)
    x_hat = (
        torch.tensor([0.5, 0.5, 0.5, 0.2, 0.2, 0.2]).reshape(1, 2, 3).transpose(1, 2).reshape(1, 3, 2, 1, 1)
    )
    occ = torch.tensor([1.0, 0.0]).reshape(1, 1, 2, 1, 1)
    # voxel 0: C(x) = (0.4, -0.2, -0.2), C(x_hat) = 0 -> 0.24; voxel 1 masked out
    out = rgb_recon_loss(x_hat, x, occ, use_chroma=True, lambda_chroma=500.0)
    mse = 0.4**2 + 0.2**2 + 0.2**2
    assert out["chroma"].item() == pytest.approx(0.24, rel=1e-5)
    assert out["mse"].item() == pytest.approx(mse, rel=1e-5)
    assert out["rec"].item() == pytest.approx(mse + 500 * 0.24, rel=1e-5)
    # the mask is the ground-truth occupancy channel: a black occupied voxel still counts
    assert torch.allclose(chroma(x)[0, :, 0].flatten(), torch.tensor([0.4, -0.2, -0.2]), atol=1e-6)
    assert "chroma" not in rgb_recon_loss(x_hat, x, occ, use_chroma=False, lambda_chroma=500.0)
    with pytest.raises(ValueError, match="occ"):
        rgb_recon_loss(x_hat, x, None, use_chroma=True, lambda_chroma=500.0)


def test_weighted_bce_and_dice_hand_values():
    t = torch.tensor([1.0, 0.0, 0.0, 0.0]).reshape(1, 1, 4)
    p = torch.tensor([0.8, 0.1, 0.2, 0.5]).reshape(1, 1, 4)
    out = occ_recon_loss(p, torch.log1p(-p), t, kind="bce_dice", lambda_dice=0.2, dice_eps=1e-6)
    alpha = 3.0  # f = 1/4
    wbce = -alpha * math.log(0.8) - math.log(0.9) - math.log(0.8) - math.log(0.5)
    dice = 1 - (2 * 0.8 + 1e-6) / (1.6 + 1.0 + 1e-6)
    assert out["pos_weight"].item() == pytest.approx(alpha)
    assert out["wbce"].item() == pytest.approx(wbce, rel=1e-5)
    assert out["dice"].item() == pytest.approx(dice, rel=1e-5)
    assert out["rec"].item() == pytest.approx(wbce + 0.2 * dice, rel=1e-5)
    assert soft_dice(t, t).item() == pytest.approx(0.0, abs=1e-6)
    mse = occ_recon_loss(p, torch.log1p(-p), t, kind="mse", lambda_dice=0.2, dice_eps=1e-6)
    assert mse["rec"].item() == pytest.approx(0.04 + 0.01 + 0.04 + 0.25, rel=1e-5)


def test_kl_terms_hand_values():
    # Gaussian: KL(N(0.1, e^{-1}) || N(0, 0.2^2)) per dim
    mu, lv, s = 0.1, -1.0, 0.2
    g = 0.5 * (math.exp(lv) / s**2 + mu**2 / s**2 - 1 - lv + math.log(s**2))
    assert kl_gaussian(torch.tensor([[mu]]), torch.tensor([[lv]]), 0.0, s).item() == pytest.approx(
        g, rel=1e-5
    )
    # Beta(2, 3) || Beta(1, 1) = ln B(1,1) - ln B(2,3) + (2-1)ψ(2) + (3-1)ψ(3) + (1-2+1-3)ψ(5)
    dg = torch.digamma
    ref = -math.log(1 / 12) + dg(torch.tensor(2.0)) + 2 * dg(torch.tensor(3.0)) - 3 * dg(torch.tensor(5.0))
    assert kl_beta(torch.tensor(2.0), torch.tensor(3.0), 1.0, 1.0).item() == pytest.approx(
        ref.item(), rel=1e-5
    )
    # masking by z_t and batch mean
    B, M = 2, 3
    z = torch.zeros(B, M, 3)
    z_t = torch.tensor([[1.0, 0.0, 0.5], [0.0, 0.0, 0.0]])
    off_mu = torch.full((B, M, 3), mu)
    off_lv = torch.full((B, M, 3), lv)
    a, b = beta_from_logit(torch.zeros(B, M))
    out = kl_terms(
        offset_mu=off_mu,
        offset_logvar=off_lv,
        scale_mu=z + logit(0.25),
        scale_logvar=z + 2 * math.log(0.3),
        t_a=a,
        t_b=b,
        z_t=z_t,
        f_mu=z[..., :2],
        f_logvar=z[..., :2],
        bg_mu=torch.zeros(B, 4),
        bg_logvar=torch.zeros(B, 4),
        offset_prior_std=s,
        scale_prior_mu=logit(0.25),
        scale_prior_std=0.3,
        transparency_prior=(0.01, 0.01),
    )
    assert out["kl_offset"].item() == pytest.approx(3 * g * 1.5 / 2, rel=1e-5)  # (1 + 0.5) * 3 dims / batch 2
    assert out["kl_scale"].item() == pytest.approx(0.0, abs=1e-5)  # posterior == prior
    assert out["kl_f"].item() == pytest.approx(0.0, abs=1e-6) and out["kl_bg"].item() == pytest.approx(
        0.0, abs=1e-6
    )
    kt = kl_beta(torch.tensor(1.0), torch.tensor(1.0), 0.01, 0.01).item()
    assert out["kl_t"].item() == pytest.approx(3 * kt, rel=1e-5)  # unmasked: all 3 particles per sample


def test_beta_from_logit_mean():
    a, b = beta_from_logit(torch.tensor([0.0, 1.0]))
    assert torch.allclose(a / (a + b), torch.sigmoid(torch.tensor([0.0, 2.0])))


def test_occupancy_bias_init_takes_effect():
    pd = ParticleDecoder(4, 1, 8, 4, (1, 2), 16, occ_bias_init=0.05)
    bd = BackgroundDecoder(4, 1, (8, 8, 8), 4, (1, 2), 16, occ_bias_init=0.05)
    for d in (pd, bd):
        assert torch.allclose(d.out_conv.bias, torch.full_like(d.out_conv.bias, logit(0.05)))
    cfg = DLP3DVoxelConfig(
        variant="occ",
        n_proposals=8,
        n_particles=4,
        base_channels=4,
        fg_mults=(1, 2),
        bg_mults=(1, 2),
        patch_size=4,
        hidden_dim=16,
    )
    m = DLP3DVoxel(cfg, (16, 16, 16))
    for conv in (m.particle_dec.out_conv, m.bg_dec.out_conv):
        assert torch.allclose(conv.bias, torch.full_like(conv.bias, logit(0.05)))
    # with zeroed weights the decoders output exactly logit(0.05)
    with torch.no_grad():
        m.bg_dec.out_conv.weight.zero_()
        out = m.bg_dec(torch.randn(2, cfg.d_bg))
    assert out.shape == (2, 1, 16, 16, 16)
    assert torch.allclose(torch.sigmoid(out), torch.full_like(out, 0.05), atol=1e-6)
    rgb = DLP3DVoxel(cfg.replace(variant="rgb"), (16, 16, 16))
    assert not torch.allclose(
        rgb.bg_dec.out_conv.bias, torch.full_like(rgb.bg_dec.out_conv.bias, logit(0.05))
    )


def test_rgb_patches_start_nearly_transparent():
    cfg = DLP3DVoxelConfig(
        n_proposals=8,
        n_particles=4,
        base_channels=4,
        fg_mults=(1, 2),
        bg_mults=(1, 2),
        patch_size=4,
        hidden_dim=16,
    )
    rgb = DLP3DVoxel(cfg, (16, 16, 16))
    b = rgb.particle_dec.out_conv.bias  # sub-voxel conv: channels 0..7 are the alpha channel
    assert torch.allclose(b[:8], torch.full((8,), logit(0.05))) and b[8:].abs().max() < 1.0
    with torch.no_grad():
        alpha = torch.sigmoid(rgb.particle_dec(torch.randn(16, cfg.d_obj))[:, 0])
    assert 0.02 < alpha.mean().item() < 0.1
