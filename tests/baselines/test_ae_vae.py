"""AE / VAE baselines: shapes and ranges per modality, the 3D-DLP losses, β·KL, overfitting, bad input."""

import pytest
import torch

from dlp3d.baselines.ae.configuration_ae import AEConfig
from dlp3d.baselines.ae.modeling_ae import AEModel, build_ae
from dlp3d.baselines.common.losses import rgbd_loss
from dlp3d.baselines.vae.configuration_vae import VAEConfig
from dlp3d.baselines.vae.modeling_vae import VAEModel, build_vae
from dlp3d.core.models.base import ReconOutput
from dlp3d.core.models.voxel import losses as vl

TINY = dict(base_channels=8, ch_mult=(1, 2), blocks=1, latent_channels=4)


def voxel_batch(modality: str, b: int = 2, n: int = 8, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    occ = (torch.rand(b, 1, n, n, n, generator=g) < 0.15).float()
    if modality == "occ_voxels":
        return {"x": occ.clone(), "occ": occ}
    rgb = torch.rand(b, 3, n, n, n, generator=g) * occ
    return {"x": rgb, "occ": occ}


def rgbd_batch(b: int = 2, n: int = 16, seed: int = 0, views: int | None = None) -> dict:
    g = torch.Generator().manual_seed(seed)
    shape = (b, 4, n, n) if views is None else (b, views, 4, n, n)
    coarse = torch.rand(*shape[:-2], 4, 4, generator=g)  # piecewise-constant images: compressible
    x = coarse.repeat_interleave(n // 4, -1).repeat_interleave(n // 4, -2)
    valid = torch.ones(*shape[:-3], 1, n, n, dtype=torch.bool)
    return {"x": x, "valid": valid}


def batch_for(modality: str) -> dict:
    return rgbd_batch() if modality == "rgbd" else voxel_batch(modality)


MODALITIES = ["rgb_voxels", "occ_voxels", "rgbd"]
INFO = {
    "rgb_voxels": {"kind": "voxels", "channels": 3},
    "occ_voxels": {"kind": "voxels", "channels": 1},
    "rgbd": {"kind": "rgbd", "channels": 4},
}


@pytest.mark.parametrize("modality", MODALITIES)
@pytest.mark.parametrize("variational", [False, True])
def test_shapes_ranges_and_terms(modality, variational):
    model = (
        build_vae(VAEConfig(**TINY), INFO[modality])
        if variational
        else build_ae(AEConfig(**TINY), INFO[modality])
    )
    assert model.modality == modality and model.dims == (2 if modality == "rgbd" else 3)
    batch = batch_for(modality)
    out = model(batch)
    assert out["recon"].shape == batch["x"].shape
    terms = model.loss(batch, out)
    expected = {
        "rgb_voxels": {"mse", "chroma"},
        "occ_voxels": {"wbce", "dice"},
        "rgbd": {"rec_rgb", "rec_depth"},
    }
    assert expected[modality] | {"rec", "loss"} <= set(terms)
    assert ("kl" in terms) == variational
    assert all(torch.isfinite(v) and v.shape == () for v in terms.values())
    model.eval()
    r = model.reconstruct(batch)
    assert isinstance(r, ReconOutput) and r.recon.shape == batch["x"].shape and r.entity_masks is None
    assert 0.0 <= float(r.recon.min()) and float(r.recon.max()) <= 1.0
    if variational:  # eval mode decodes the posterior mean: deterministic
        assert torch.equal(model.reconstruct(batch).recon, r.recon)


def test_losses_are_the_voxel_models_functions():
    torch.manual_seed(0)
    model = AEModel(AEConfig(**TINY, lambda_chroma=3.0), "rgb_voxels")
    batch = voxel_batch("rgb_voxels")
    out = model(batch)
    ref = vl.rgb_recon_loss(out["recon"], batch["x"], batch["occ"], use_chroma=True, lambda_chroma=3.0)
    terms = model.loss(batch, out)
    for k in ("mse", "chroma", "rec"):
        assert torch.allclose(terms[k], ref[k])
    occ_model = AEModel(AEConfig(**TINY, lambda_dice=0.7), "occ_voxels")
    batch = voxel_batch("occ_voxels")
    out = occ_model(batch)
    ref = vl.occ_recon_loss(
        out["recon"], torch.log1p(-out["recon"]), batch["x"], kind="bce_dice", lambda_dice=0.7, dice_eps=1e-6
    )
    terms = occ_model.loss(batch, out)
    assert torch.allclose(terms["wbce"], ref["wbce"], rtol=1e-4) and torch.allclose(
        terms["dice"], ref["dice"]
    )


def test_rgbd_loss_hand_computed():
    x = torch.zeros(2, 4, 2, 2)
    recon = torch.zeros(2, 4, 2, 2)
    recon[0, 0, 0, 0] = 0.5  # rgb error 0.25 in sample 0
    recon[1, 3] = 1.0  # depth error 1 at 4 pixels of sample 1, one of them invalid
    valid = torch.ones(2, 1, 2, 2, dtype=torch.bool)
    valid[1, 0, 0, 0] = False
    t = rgbd_loss(recon, x, depth_weight=2.0, valid=valid)
    assert t["rec_rgb"].item() == pytest.approx(0.25 / 2)
    assert t["rec_depth"].item() == pytest.approx(3.0 / 2)
    assert t["rec"].item() == pytest.approx(0.125 + 2 * 1.5)


def test_vae_kl_and_beta():
    model = VAEModel(VAEConfig(**TINY, beta=0.5), "occ_voxels")
    batch = voxel_batch("occ_voxels")
    out = model(batch)
    mu, logvar = out["mu"].flatten(1), out["logvar"].flatten(1)
    kl = (0.5 * (logvar.exp() + mu**2 - 1 - logvar)).sum(1).mean()
    terms = model.loss(batch, out)
    assert torch.allclose(terms["kl"], kl, rtol=1e-5)
    assert torch.allclose(terms["loss"], terms["rec"] + 0.5 * kl, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("modality", MODALITIES)
@pytest.mark.parametrize("cls,cfg_cls", [(AEModel, AEConfig), (VAEModel, VAEConfig)])
def test_overfit_loss_decreases(modality, cls, cfg_cls):
    torch.manual_seed(0)
    model = cls(cfg_cls(**TINY), modality)
    batch = batch_for(modality)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        terms = model.loss(batch, model(batch))
        opt.zero_grad()
        terms["rec"].backward()
        opt.step()
        losses.append(terms["rec"].item())
    assert losses[-1] < 0.7 * losses[0], losses


def test_multiview_rgbd_folds_views():
    model = AEModel(AEConfig(**TINY), "rgbd")
    batch = rgbd_batch(views=3)
    out = model(batch)
    assert out["recon"].shape == (6, 4, 16, 16)
    assert torch.isfinite(model.loss(batch, out)["loss"])
    model.eval()
    assert model.reconstruct(batch).recon.shape == (2, 3, 4, 16, 16)


def test_bad_inputs():
    model = AEModel(AEConfig(**TINY), "rgb_voxels")
    with pytest.raises(ValueError, match="3 channels"):
        model({"x": torch.rand(1, 1, 8, 8, 8), "occ": torch.ones(1, 1, 8, 8, 8)})
    with pytest.raises(KeyError, match="occ"):
        model({"x": torch.rand(1, 3, 8, 8, 8)})
    model.eval()
    assert model.reconstruct({"x": torch.rand(1, 3, 8, 8, 8)}).recon.shape == (1, 3, 8, 8, 8)  # no occ needed
    model.train()
    bad = voxel_batch("rgb_voxels")
    bad["x"][0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        model(bad)
    with pytest.raises(ValueError, match="divisible"):
        model({"x": torch.rand(1, 3, 6, 6, 6), "occ": torch.ones(1, 1, 6, 6, 6)})
    with pytest.raises(ValueError, match="shape"):
        model({"x": torch.rand(3, 8, 8, 8), "occ": torch.ones(1, 8, 8, 8)})
    with pytest.raises(KeyError, match="'x'"):
        model({"rgb": torch.rand(1, 3, 8, 8, 8)})
    with pytest.raises(ValueError, match="no modality"):
        build_ae(AEConfig(**TINY), {"kind": "voxels", "channels": 4})
