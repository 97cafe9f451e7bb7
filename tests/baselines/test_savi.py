"""SAVi baseline: shapes/ranges, masks, slot permutation invariance, predictor, overfit, bad input."""

import pytest
import torch

from dlp3d.baselines.savi.configuration_savi import SAViConfig
from dlp3d.baselines.savi.modeling_savi import SAViModel, build_savi, mask_centroids

TINY = dict(num_slots=4, slot_dim=16, mlp_hidden=32, enc_channels=16, dec_channels=16, dec_upsamplings=2)


def scene(b: int = 2, n: int = 16, views: int | None = None, seed: int = 0) -> dict:
    """Two coloured squares at random places on a grey background; depth lower on the squares."""
    g = torch.Generator().manual_seed(seed)
    lead = (b,) if views is None else (b, views)
    x = torch.full((*lead, 4, n, n), 0.5)
    x[..., 3, :, :] = 0.9
    flat = x.reshape(-1, 4, n, n)
    for img in flat:
        for _ in range(2):
            r, c = torch.randint(0, n - 5, (2,), generator=g).tolist()
            img[:3, r : r + 5, c : c + 5] = torch.rand(3, 1, 1, generator=g)
            img[3, r : r + 5, c : c + 5] = 0.3
    return {"x": flat.reshape(*lead, 4, n, n), "valid": torch.ones(*lead, 1, n, n, dtype=torch.bool)}


def test_shapes_ranges_masks():
    model = SAViModel(SAViConfig(**TINY))
    batch = scene()
    out = model(batch)
    assert out["recon"].shape == (2, 1, 4, 16, 16) and out["masks"].shape == (2, 1, 4, 1, 16, 16)
    assert out["slots"].shape == (2, 1, 4, 16) and out["attn"].shape == (2, 1, 4, 256)
    terms = model.loss(batch, out)
    assert {"rec_rgb", "rec_depth", "rec", "loss"} <= set(terms) and all(
        torch.isfinite(v) for v in terms.values()
    )
    model.eval()
    r = model.reconstruct(batch)
    assert r.recon.shape == (2, 4, 16, 16) and r.entity_masks.shape == (2, 4, 16, 16)
    assert 0 <= r.recon.min() and r.recon.max() <= 1
    assert torch.allclose(r.entity_masks.sum(1), torch.ones(2, 16, 16), atol=1e-5)
    assert r.keypoints.shape == (2, 4, 2) and r.keypoints.abs().max() <= 1


def test_mask_centroids_hand_computed():
    m = torch.zeros(1, 1, 4, 4)
    m[0, 0, 0, 3] = 1.0  # top-right pixel: x centre (2·3+1)/4 − 1 = 0.75, y = −0.75
    assert torch.allclose(mask_centroids(m), torch.tensor([[[0.75, -0.75]]]))


def test_slot_permutation_invariance():
    torch.manual_seed(0)
    model = SAViModel(SAViConfig(**TINY)).eval()
    batch = scene()
    init = model.initial_slots(2)
    perm = torch.tensor([2, 0, 3, 1])
    a = model.reconstruct(batch, init_slots=init)
    b = model.reconstruct(batch, init_slots=init[:, perm])
    assert torch.allclose(a.recon, b.recon, atol=1e-5)
    assert torch.allclose(a.entity_masks[:, perm], b.entity_masks, atol=1e-5)
    assert not torch.allclose(a.entity_masks, b.entity_masks, atol=1e-3)  # the masks really moved


def test_sequence_uses_predictor():
    model = SAViModel(SAViConfig(**TINY))
    batch = scene(views=2)
    out = model(batch)
    assert out["recon"].shape == (2, 2, 4, 16, 16)
    model.loss(batch, out)["loss"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.predictor.parameters())
    model.eval()
    r = model.reconstruct(batch)
    assert r.recon.shape == (2, 2, 4, 16, 16) and r.entity_masks.shape == (2, 2, 4, 16, 16)


def test_overfit_loss_decreases():
    torch.manual_seed(0)
    model = SAViModel(SAViConfig(**TINY))
    batch = scene()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(40):
        terms = model.loss(batch, model(batch))
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        losses.append(terms["loss"].item())
    assert min(losses[-5:]) < 0.5 * losses[0], losses


def test_bad_inputs():
    model = SAViModel(SAViConfig(**TINY))
    with pytest.raises(ValueError, match="4 channels"):
        model({"x": torch.rand(1, 3, 16, 16)})
    with pytest.raises(ValueError, match="divisible"):
        model({"x": torch.rand(1, 4, 18, 18)})
    x = torch.rand(1, 4, 16, 16)
    x[0, 3, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="NaN or inf"):
        model({"x": x})
    with pytest.raises(ValueError, match="RGB-D baseline"):
        build_savi(SAViConfig(**TINY), {"kind": "voxels", "channels": 3})
