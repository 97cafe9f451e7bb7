"""SLATE baseline: dVAE token round trip, τ schedule, greedy decoding with the KV cache, slot permutation
invariance, overfitting, bad input."""

import math

import pytest
import torch
import torch.nn.functional as F

from dlp3d.baselines.slate.configuration_slate import SLATEConfig
from dlp3d.baselines.slate.modeling_slate import SLATEModel, build_slate

from .test_savi import scene

TINY = dict(
    vocab_size=16,
    dvae_channels=16,
    d_model=32,
    num_slots=4,
    slot_dim=32,
    mlp_hidden=32,
    tf_layers=2,
    tf_heads=2,
    tau_steps=10,
    dropout=0.0,
)
INFO = {"kind": "rgbd", "channels": 4, "spatial_shape": (16, 16)}


def make(**kw) -> SLATEModel:
    return build_slate(SLATEConfig(**{**TINY, **kw}), INFO)


def test_shapes_and_terms():
    model = make()
    batch = scene()
    out = model(batch)
    assert out["dvae_recon"].shape == (2, 4, 16, 16)
    assert out["token_logits"].shape == (2, 16, 16) and out["tokens"].shape == (2, 16)
    assert out["cross_attn"].shape == (2, 16, 4)
    terms = model.loss(batch, out)
    assert {"rec_rgb", "rec_depth", "rec", "ce", "loss"} <= set(terms)
    assert torch.allclose(terms["loss"], terms["rec"] + terms["ce"])
    # CE starts near L · log V for an untrained transformer
    assert abs(terms["ce"].item() - 16 * math.log(16)) < 0.5 * 16 * math.log(16)
    model.eval()
    r = model.reconstruct(batch)
    assert r.recon.shape == (2, 4, 16, 16) and r.entity_masks.shape == (2, 4, 16, 16)
    assert 0 <= r.recon.min() and r.recon.max() <= 1
    assert torch.allclose(r.entity_masks.sum(1), torch.ones(2, 16, 16), atol=1e-5)
    assert torch.equal(model.reconstruct(batch).recon, r.recon)  # deterministic evaluation


@pytest.mark.slow
def test_dvae_token_round_trip():
    torch.manual_seed(0)
    model = make().eval()
    x = scene()["x"]
    tokens = model.tokenize(x)
    assert tokens.shape == (2, 4, 4) and tokens.dtype == torch.long
    assert 0 <= int(tokens.min()) and int(tokens.max()) < 16
    # tokens → one-hot codes → tokens is the identity, and decoding them is the dVAE's hard-code decoding
    onehot = F.one_hot(tokens, 16).permute(0, 3, 1, 2).float()
    assert torch.equal(onehot.argmax(1), tokens)
    assert torch.allclose(model.decode_tokens(tokens), model.dvae.decode(onehot))
    # eval-mode forward decodes exactly these hard codes
    assert torch.allclose(model({"x": x})["dvae_recon"], model.decode_tokens(tokens))
    # encode → decode → encode: after a short dVAE fit the codes survive the round trip
    model.train()
    opt = torch.optim.Adam(model.dvae.parameters(), lr=3e-3)
    batch = scene(b=4)
    for _ in range(40):
        terms = model.loss(batch, model(batch))
        opt.zero_grad()
        terms["rec"].backward()
        opt.step()
    model.eval()
    tokens = model.tokenize(batch["x"])
    again = model.tokenize(model.decode_tokens(tokens))
    assert (again == tokens).float().mean() >= 0.95


def test_tau_anneal_and_step_counter():
    model = make(tau_start=1.0, tau_final=0.1, tau_steps=10)
    assert model.tau() == pytest.approx(1.0)
    batch = scene()
    for _ in range(5):
        model(batch)
    assert int(model.train_step) == 5 and model.tau() == pytest.approx(0.55)
    model.eval()
    model(batch)
    assert int(model.train_step) == 5  # eval forwards do not advance the schedule
    model.train_step.fill_(20)
    assert model.tau() == pytest.approx(0.1)
    assert "train_step" in model.state_dict()  # resumes with the checkpoint


def test_kv_cache_generation_matches_full_pass():
    torch.manual_seed(0)
    model = make().eval()
    slots = model.initial_slots(2)
    tokens, masks = model.generate_tokens(slots)
    seq = model._embed(tokens.flatten(1))[:, :-1]
    logits, w = model._decode_tf(seq, model.slot_proj(slots))
    assert torch.equal(
        logits.argmax(-1), tokens.flatten(1)
    )  # greedy: each token is the argmax given its prefix
    assert torch.allclose(w.transpose(1, 2).reshape(masks.shape), masks, atol=1e-5)


def test_slot_permutation_invariance():
    torch.manual_seed(0)
    model = make().eval()
    batch = scene()
    init = model.initial_slots(2)
    perm = torch.tensor([3, 1, 0, 2])
    a = model.reconstruct(batch, init_slots=init)
    b = model.reconstruct(batch, init_slots=init[:, perm])
    assert torch.allclose(a.recon, b.recon, atol=1e-5)
    assert torch.allclose(a.entity_masks[:, perm], b.entity_masks, atol=1e-4)
    assert not torch.allclose(a.entity_masks, b.entity_masks, atol=1e-3)


@pytest.mark.slow
def test_overfit_loss_decreases():
    torch.manual_seed(0)
    model = make()
    batch = scene()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    rec, ce = [], []
    for _ in range(40):
        terms = model.loss(batch, model(batch))
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        first = first or terms["loss"].item()
        rec.append(terms["rec"].item())
        ce.append(terms["ce"].item())
    assert min(rec[-5:]) < 0.5 * rec[0], rec
    assert min(ce[-5:]) < 0.7 * ce[0], ce


def test_bad_inputs():
    model = make()
    with pytest.raises(ValueError, match="differs from the model"):
        model({"x": torch.rand(1, 4, 32, 32)})
    with pytest.raises(ValueError, match="4 channels"):
        model({"x": torch.rand(1, 1, 16, 16)})
    with pytest.raises(ValueError, match="divisible"):
        build_slate(SLATEConfig(**TINY), {"kind": "rgbd", "channels": 4, "spatial_shape": (18, 18)})
    with pytest.raises(ValueError, match="spatial_shape"):
        build_slate(SLATEConfig(**TINY), {"kind": "rgbd", "channels": 4})
