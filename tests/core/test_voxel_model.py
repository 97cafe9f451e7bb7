"""DLP3DVoxel (3D-DLP-VC / 3D-DLP-V): shapes, input checks, invariances, determinism, editing, tokens."""

import pytest
import torch

from dlp3d.core.edit import move_particle, remove_particle, scale_particle
from dlp3d.core.models.base import ReconOutput
from dlp3d.core.models.voxel.config import DLP3DVoxelConfig
from dlp3d.core.models.voxel.model import DLP3DVoxel
from dlp3d.core.particles import Particles
from dlp3d.core.tokens import pack_tokens, token_dim, unpack_tokens


def tiny(**kw) -> DLP3DVoxelConfig:
    base = dict(
        n_proposals=8,
        n_particles=4,
        base_channels=4,
        fg_mults=(1, 2),
        bg_mults=(1, 2),
        patch_size=4,
        hidden_dim=32,
        kmeans_keep=1000,
        kmeans_samples=256,
    )
    base.update(kw)
    return DLP3DVoxelConfig(**base)


def scene(shape=(16, 16, 16), B=2, shift=0):
    D, H, W = shape
    x = torch.zeros(B, 3, D, H, W)
    occ = torch.zeros(B, 1, D, H, W)
    boxes = [
        ((3, 7), (3, 7), (3 + shift, 7 + shift), (0.9, 0.1, 0.1)),
        ((8, 12), (9, 13), (6 + shift, 10 + shift), (0.1, 0.8, 0.2)),
        ((3, 6), (10, 14), (10 + shift, 13 + shift), (0.2, 0.3, 0.9)),
    ]
    for (z0, z1), (y0, y1), (x0, x1), c in boxes:
        x[:, :, z0:z1, y0:y1, x0:x1] = torch.tensor(c)[:, None, None, None]
        occ[:, :, z0:z1, y0:y1, x0:x1] = 1
    labels = torch.full((B, D, H, W), -1, dtype=torch.long)
    return {"x": x, "occ": occ, "labels": labels, "index": torch.arange(B)}


@pytest.mark.slow
@pytest.mark.parametrize("shape", [(16, 16, 16), (32, 32, 32), (16, 24, 32)])
@pytest.mark.parametrize("variant", ["rgb", "occ"])
def test_shapes_and_protocol(shape, variant):
    cfg = tiny(variant=variant)
    m = DLP3DVoxel(cfg, shape)
    b = scene(shape)
    if variant == "occ":
        b["x"] = b["occ"].clone()
    out = m(b)
    C = 3 if variant == "rgb" else 1
    assert out["recon"].shape == (2, C, *shape)
    terms = m.loss(b, out)
    assert terms["loss"].dim() == 0 and torch.isfinite(terms["loss"])
    for k in ("rec", "kl", "kl_offset", "kl_scale", "kl_t", "kl_f", "kl_bg", "obj"):
        assert k in terms
    assert ("chroma" in terms) == (variant == "rgb")
    assert ("wbce" in terms and "dice" in terms) == (variant == "occ")
    terms["loss"].backward()
    m.eval()
    r = m.reconstruct(b)
    assert isinstance(r, ReconOutput)
    assert r.recon.shape == (2, C, *shape) and r.entity_masks.shape == (2, 4, *shape)
    assert r.bg_mask.shape == (2, 1, *shape) and r.keypoints.shape == (2, 4, 3) and r.presence.shape == (2, 4)
    assert float(r.recon.min()) >= 0 and float(r.recon.max()) <= 1
    if variant == "rgb":  # particle shares + background share = 1 everywhere
        assert torch.allclose(
            r.entity_masks.sum(1, keepdim=True) + r.bg_mask, torch.ones_like(r.bg_mask), atol=1e-5
        )
    p = m.encode(b["x"])
    assert isinstance(p, Particles) and p.z_p.shape == (2, 4, 3) and p.z_f.shape == (2, 4, cfg.d_obj)
    assert p.proposals.shape == (2, 8, 3) and p.z_c is None
    d = m.decode(p)
    assert d["recon"].shape == (2, C, *shape) and d["masks"].shape == (2, 4, *shape)


def test_bad_input_errors():
    m = DLP3DVoxel(tiny(), (16, 16, 16))
    b = scene()
    with pytest.raises(ValueError, match=r"\[B, 3, 16, 16, 16\]"):
        m({"x": b["x"][:, :1], "occ": b["occ"]})
    with pytest.raises(ValueError, match=r"\[B, 3, 16, 16, 16\]"):
        m({"x": torch.zeros(2, 3, 16, 16, 8), "occ": b["occ"]})
    with pytest.raises(ValueError, match=r"batch\['occ'\]"):
        m({"x": b["x"], "occ": b["occ"][..., :8]})
    bad = b["x"].clone()
    bad[0, 0, 1, 2, 3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        m({"x": bad, "occ": b["occ"]})
    with pytest.raises(ValueError, match="'x'"):
        m({"occ": b["occ"]})
    with pytest.raises(ValueError, match="voxel datasets|kind"):
        from dlp3d.core.models.registry import get_model_entry

        get_model_entry("3d-dlp-vc").build(
            tiny(), {"kind": "rgbd", "channels": 4, "name": "x", "spatial_shape": (8, 8)}
        )
    with pytest.raises(ValueError, match="channels"):
        get_model_entry("3d-dlp-vc").build(
            tiny(), {"kind": "voxels", "channels": 1, "name": "o", "spatial_shape": (16, 16, 16)}
        )


def test_permuting_particles_leaves_reconstruction_unchanged():
    torch.manual_seed(0)
    for variant in ("rgb", "occ"):
        m = DLP3DVoxel(tiny(variant=variant), (16, 16, 16)).eval()
        b = scene()
        x = b["x"] if variant == "rgb" else b["occ"]
        p = m.encode(x)
        perm = torch.tensor([2, 0, 3, 1])
        a, c = m.decode(p), m.decode(p.permute(perm))
        assert torch.allclose(a["recon"], c["recon"], atol=1e-6)
        assert torch.allclose(a["masks"][:, perm], c["masks"], atol=1e-6)


def test_translated_scene_moves_particles_by_the_same_amount():
    torch.manual_seed(0)
    m = DLP3DVoxel(tiny(), (16, 16, 16)).eval()
    a = m.encode(scene()["x"], scene()["occ"])
    s = scene(shift=2)  # +2 voxels along x (W): +4/16 in normalised units
    b = m.encode(s["x"], s["occ"])
    assert torch.allclose(
        b.proposals - a.proposals, torch.tensor([0.25, 0.0, 0.0]).expand_as(a.proposals), atol=1e-5
    )
    assert torch.allclose(b.z_p - a.z_p, torch.tensor([0.25, 0.0, 0.0]).expand_as(a.z_p), atol=1e-4)
    assert torch.allclose(a.z_s, b.z_s, atol=1e-4) and torch.allclose(a.z_t, b.z_t, atol=1e-4)


def test_determinism_under_seed():
    m = DLP3DVoxel(tiny(), (16, 16, 16))
    b = scene()
    torch.manual_seed(3)
    l1 = m.loss(b, m(b))["loss"]
    torch.manual_seed(3)
    l2 = m.loss(b, m(b))["loss"]
    assert torch.equal(l1, l2)
    m.eval()  # eval-mode encode is deterministic without seeding (fixed prior generator, posterior means)
    torch.manual_seed(1)
    p1 = m.encode(b["x"])
    torch.manual_seed(2)
    p2 = m.encode(b["x"])
    assert torch.equal(p1.z_p, p2.z_p) and torch.equal(p1.z_f, p2.z_f)


def test_bf16_autocast_runs_and_stays_close():
    torch.manual_seed(0)
    m = DLP3DVoxel(tiny(), (16, 16, 16))
    b = scene()
    torch.manual_seed(1)
    l32 = m.loss(b, m(b))
    torch.manual_seed(1)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = m(b)
        l16 = m.loss(b, out)
    assert out["recon"].dtype == torch.float32 and l16["loss"].dtype == torch.float32
    assert abs(l16["rec"].item() - l32["rec"].item()) / l32["rec"].item() < 0.05
    l16["loss"].backward()


def test_editing_helpers_and_decoded_effect():
    torch.manual_seed(0)
    m = DLP3DVoxel(tiny(), (16, 16, 16)).eval()
    b = scene(B=1)
    p = m.encode(b["x"], b["occ"])
    p = p.replace(z_t=torch.ones_like(p.z_t))  # make every particle visible
    d0 = m.decode(p)
    moved = move_particle(p, 1, [0.25, 0.0, 0.0])
    assert torch.allclose(moved.z_p[0, 1] - p.z_p[0, 1], torch.tensor([0.25, 0.0, 0.0]))
    assert torch.equal(moved.z_p[0, 0], p.z_p[0, 0])
    d1 = m.decode(moved)
    # the moved particle's own field (before mixing) moves by exactly +2 voxels along x (W)
    f0, f1 = d0["particle_rgb"][0, 1], d1["particle_rgb"][0, 1]
    assert torch.allclose(f1[..., 2:], f0[..., :-2], atol=1e-5)
    removed = remove_particle(p, 2)
    assert removed.z_t[0, 2] == 0 and m.decode(removed)["masks"][0, 2].abs().max() == 0
    scaled = scale_particle(p, 0, 0.5)
    assert torch.allclose(scaled.scale[0, 0], p.scale[0, 0] * 0.5, atol=1e-6)
    with pytest.raises(IndexError):
        move_particle(p, 9, [0, 0, 0])
    with pytest.raises(ValueError, match="3 numbers"):
        move_particle(p, 0, [0.1, 0.2])


def test_token_packer():
    m = DLP3DVoxel(tiny(), (16, 16, 16)).eval()
    p = m.encode(scene()["x"])
    t = pack_tokens(p)
    assert token_dim(3, 4) == 12 and t.shape == (2, 4, 12) and t.dtype == torch.float32
    assert torch.equal(t[..., 6], torch.zeros(2, 4))  # depth slot is 0 for voxels
    q = unpack_tokens(t, p.z_bg, 3)
    for f in ("z_p", "z_s", "z_t", "z_f", "z_bg"):
        assert torch.equal(getattr(q, f), getattr(p, f))
    assert q.z_c is None
    # image particles carry z_c in the depth slot; trailing caller columns are dropped on unpacking
    img = Particles(
        z_p=torch.rand(1, 3, 2),
        z_s=torch.rand(1, 3, 2),
        z_t=torch.rand(1, 3),
        z_f=torch.rand(1, 3, 4),
        z_bg=torch.rand(1, 4),
        z_c=torch.rand(1, 3),
    )
    ti = pack_tokens(img)
    assert ti.shape == (1, 3, token_dim(2, 4)) and torch.equal(ti[..., 4], img.z_c)
    qi = unpack_tokens(torch.cat([ti, torch.ones(1, 3, 2)], -1), img.z_bg, 2, n_trailing=2)
    assert torch.equal(qi.z_c, img.z_c) and torch.equal(qi.z_f, img.z_f)
    # a denoised plan's overshooting transparency is clamped to [0, 1]
    over = ti.clone()
    over[..., 5] = torch.tensor([-0.2, 0.5, 1.3])
    assert torch.equal(unpack_tokens(over, img.z_bg, 2).z_t, torch.tensor([[0.0, 0.5, 1.0]]))
    with pytest.raises(ValueError, match="need z_c"):
        pack_tokens(Particles(img.z_p, img.z_s, img.z_t, img.z_f, img.z_bg))
    with pytest.raises(ValueError, match="expected particle tokens"):
        unpack_tokens(ti[..., :6], img.z_bg, 2)


def test_transparency_warmup_keeps_particles_on_then_releases():
    m = DLP3DVoxel(tiny(transparency_warmup=2), (16, 16, 16))
    b = scene()
    for _ in range(2):
        assert torch.equal(m(b)["particles"].z_t, torch.ones(2, 4))
    assert not torch.equal(m(b)["particles"].z_t, torch.ones(2, 4))
    assert int(m.state_dict()["train_steps"]) == 3  # persisted in checkpoints: resume continues the warm-up
    m.eval()
    m2 = DLP3DVoxel(tiny(transparency_warmup=100), (16, 16, 16)).eval()
    assert not torch.equal(m2.encode(b["x"]).z_t, torch.ones(2, 4))  # eval mode is never forced on


@pytest.mark.parametrize("warmup_kl", [True, False])
def test_transparency_kl_during_warmup_is_optional(warmup_kl):
    # warm-up: the decoder sees z_t = 1, so the only gradient reaching the transparency posterior is its KL;
    # transparency_warmup_kl=False removes it until the hand-off (the logit stays at its initial value)
    torch.manual_seed(0)
    m = DLP3DVoxel(tiny(transparency_warmup=1, transparency_warmup_kl=warmup_kl), (16, 16, 16))
    b = scene()
    for step in range(2):  # step 0 in the warm-up, step 1 after it
        out = m(b)
        out["t_a"].retain_grad()
        m.loss(b, out)["loss"].backward()
        g = out["t_a"].grad
        moved = g is not None and bool(g.abs().sum() > 0)
        assert moved == (warmup_kl or step == 1), (step, warmup_kl)
        m.zero_grad()
    # a config holding the compat value hashes like one from before the field existed
    from dlp3d.core.config import config_hash

    base = tiny()
    assert config_hash(base) == config_hash(base.replace(transparency_warmup_kl=True))
    assert config_hash(base) != config_hash(base.replace(transparency_warmup_kl=False))
