"""2D-DLP / 3D-DLP-D models: shapes (split vs unified), invariances, determinism, bad input, optimisation."""

import pytest
import torch

from dlp3d.core.models.image import DLP2D, DLP3DD, DLP2DConfig, DLP3DDConfig, encode_multiview
from dlp3d.core.models.image.presets import PRESETS_3DD
from dlp3d.core.models.image.register import build_3d_dlp_d
from dlp3d.core.particles import Particles

SMOKE = PRESETS_3DD("smoke", "generic-shapes-rgbd").model.to_dict()


def _cfg(cls=DLP3DDConfig, **kw):
    return cls.from_dict({k: v for k, v in {**SMOKE, **kw}.items() if k in cls.__dataclass_fields__})


def _batch(b=2, s=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b, 4, s, s, generator=g)
    return {"x": x, "valid": torch.ones(b, 1, s, s, dtype=torch.bool)}


def test_split_vs_unified_shapes():
    batch = _batch()
    c = _cfg()
    m, g = c.n_particles, c.glimpse_size
    split = DLP3DD(_cfg(encoding="split")).eval()
    unified = DLP3DD(_cfg(encoding="unified")).eval()
    assert set(split.appearance_enc) == {"rgb", "depth"} and set(split.glimpse_dec) == {"rgb", "depth"}
    assert set(unified.appearance_enc) == {"rgbd"}
    ps, pu = split.encode(batch["x"]), unified.encode(batch["x"])
    assert ps.z_f.shape == (2, m, 2 * c.d_obj) and ps.z_bg.shape == (2, 2 * c.d_bg)
    assert pu.z_f.shape == (2, m, c.d_obj) and pu.z_bg.shape == (2, c.d_bg)
    for p in (ps, pu):
        assert isinstance(p, Particles) and p.z_c.shape == (2, m) and p.z_p.shape == (2, m, 2)
        assert p.proposals.shape == (2, c.n_proposals, 2)
    for model in (split, unified):
        out = model(batch)
        assert out["recon"].shape == (2, 4, 32, 32)
        assert out["patches"].shape == (2, m, 5, g, g)  # α + RGB + depth
        assert out["masks"].shape == (2, m, 32, 32)
    # 2D-DLP: one RGB branch, 3-channel reconstruction, depth ignored
    m2 = DLP2D(_cfg(DLP2DConfig)).eval()
    out2 = m2(batch)
    assert out2["recon"].shape == (2, 3, 32, 32) and out2["patches"].shape == (2, m, 4, g, g)
    other = dict(batch, x=torch.cat([batch["x"][:, :3], torch.rand(2, 1, 32, 32)], 1))
    assert torch.allclose(m2(other)["recon"], out2["recon"])
    assert torch.allclose(m2({"x": batch["x"][:, :3]})["recon"], out2["recon"])


def test_reconstruct_follows_the_protocol():
    model = DLP3DD(_cfg()).eval()
    r = model.reconstruct(_batch())
    m = model.cfg.n_particles
    assert r.recon.shape == (2, 4, 32, 32) and 0 <= r.recon.min() and r.recon.max() <= 1
    assert r.entity_masks.shape == (2, m, 32, 32) and r.bg_mask.shape == (2, 1, 32, 32)
    total = r.entity_masks.sum(1, keepdim=True) + r.bg_mask
    assert torch.allclose(total, torch.ones_like(total), atol=1e-5)
    assert r.keypoints.shape == (2, m, 2) and r.scales.shape == (2, m, 2) and r.presence.shape == (2, m)
    p = model.encode(_batch()["x"])
    assert torch.allclose(r.scales, 2 * p.scale, atol=1e-6) and torch.allclose(r.keypoints, p.z_p)


def test_permuting_particles_leaves_the_reconstruction_unchanged():
    model = DLP3DD(_cfg()).eval()
    with torch.no_grad():
        p = model.encode(_batch()["x"])
        ref = model.decode(p)
        perm = torch.randperm(p.n_particles)
        out = model.decode(p.permute(perm))
    assert torch.allclose(out["recon"], ref["recon"], atol=1e-5)
    assert torch.allclose(out["masks"], ref["masks"][:, perm], atol=1e-6)
    # decode(encode(x)) is the model's eval-mode reconstruction
    assert torch.allclose(ref["recon"].clamp(0, 1), model.reconstruct(_batch()).recon, atol=1e-5)


def test_determinism_under_a_seed():
    def run(seed):
        torch.manual_seed(seed)
        model = DLP3DD(_cfg()).train()
        out = model(_batch())
        return model.loss(_batch(), out)["loss"].item(), out["z_p"].detach()

    l1, z1 = run(3)
    l2, z2 = run(3)
    l3, _ = run(4)
    assert l1 == l2 and torch.equal(z1, z2)
    assert l1 != l3
    model = DLP3DD(_cfg()).eval()  # eval mode uses posterior means: no sampling
    assert torch.equal(model.reconstruct(_batch()).recon, model.reconstruct(_batch()).recon)


def test_bad_input_gets_a_clear_error():
    model = DLP3DD(_cfg()).eval()
    with pytest.raises(ValueError, match="4 channels"):
        model({"x": torch.rand(1, 3, 32, 32)})
    with pytest.raises(ValueError, match="image_size"):
        model({"x": torch.rand(1, 4, 48, 48)})
    with pytest.raises(ValueError, match=r"\[B, C, H, W\]"):
        model({"x": torch.rand(4, 32, 32)})
    x = torch.rand(1, 4, 32, 32)
    x[0, 3, 5, 5] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        model.encode(x)
    with pytest.raises(ValueError, match="3 \\(RGB\\) or 4"):
        DLP2D(_cfg(DLP2DConfig))({"x": torch.rand(1, 2, 32, 32)})
    with pytest.raises(ValueError, match="image_size=32"):
        build_3d_dlp_d(_cfg(), {"kind": "rgbd", "channels": 4, "spatial_shape": (64, 64)})
    with pytest.raises(ValueError, match="4-channel"):
        build_3d_dlp_d(_cfg(), {"kind": "rgbd", "channels": 3, "spatial_shape": (32, 32)})


def test_loss_terms_and_depth_validity_mask():
    torch.manual_seed(0)
    model = DLP3DD(_cfg()).train()
    batch = _batch()
    out = model(batch)
    t = model.loss(batch, out)
    for key in (
        "rec_rgb",
        "rec_depth",
        "kl_kp",
        "kl_offset",
        "kl_scale",
        "kl_depth",
        "kl_transparency",
        "kl_f_rgb",
        "kl_f_depth",
        "kl_bg_rgb",
        "kl_bg_depth",
        "obj",
        "loss",
    ):
        assert key in t and torch.isfinite(t[key]) and t[key].shape == ()
    c = model.cfg
    kl = (
        t["kl_kp"]
        + t["kl_offset"]
        + t["kl_scale"]
        + t["kl_depth"]
        + t["kl_transparency"]
        + c.beta_f * (t["kl_f_rgb"] + t["kl_f_depth"] + t["kl_bg_rgb"] + t["kl_bg_depth"])
    )
    total = (
        c.beta_rec * (t["rec_rgb"] + c.depth_weight * t["rec_depth"]) + c.beta_kl * kl + c.beta_obj * t["obj"]
    )
    assert torch.allclose(t["loss"], total, rtol=1e-5)
    assert torch.allclose(t["obj"], (out["z_t"].sum(1) ** 2).mean())
    # invalid-depth pixels do not count in the depth term
    valid = torch.ones_like(batch["valid"])
    valid[:, :, :16] = False
    changed = batch["x"].clone()
    changed[:, 3, :16] = 0.0
    a = model.loss({"x": batch["x"], "valid": valid}, out)["rec_depth"]
    b = model.loss({"x": changed, "valid": valid}, out)["rec_depth"]
    assert torch.allclose(a, b) and a < t["rec_depth"]


@pytest.mark.slow
def test_a_few_optimiser_steps_reduce_the_loss():
    torch.manual_seed(0)
    model = DLP3DD(_cfg())
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    batch = _batch(b=4)

    def eval_loss():
        model.eval()
        with torch.no_grad():
            return model.loss(batch, model(batch))["loss"].item()

    before = eval_loss()
    model.train()
    for _ in range(12):
        loss = model.loss(batch, model(batch))["loss"]
        opt.zero_grad()
        loss.backward()
        assert all(p.grad is None or torch.isfinite(p.grad).all() for p in model.parameters())
        opt.step()
    assert eval_loss() < before


def test_multiview_concatenates_the_views_particles():
    model = DLP3DD(_cfg()).eval()
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 3, 4, 32, 32, generator=g)  # B = 2 samples, V = 3 views
    p, view_ids = encode_multiview(model, x)
    m = model.cfg.n_particles
    assert (
        p.z_p.shape == (2, 3 * m, 2)
        and p.z_c.shape == (2, 3 * m)
        and p.z_bg.shape == (2, 3 * 2 * model.cfg.d_bg)
    )
    assert view_ids.shape == (2, 3 * m) and view_ids[0, m].item() == 1 and view_ids[1, -1].item() == 2
    single = model.encode(x[:, 1])  # view 1 alone gives exactly the particles of view 1 in the merged set
    assert torch.allclose(p.z_p[:, m : 2 * m], single.z_p, atol=1e-5)
    r = model.reconstruct({"x": x})
    assert r.recon.shape == x.shape
    assert r.entity_masks.shape == (2, 3 * m, 3, 32, 32) and r.bg_mask.shape == (2, 1, 3, 32, 32)
    assert r.entity_masks[:, :m, 1:].abs().max() == 0  # view-0 particles have no mass in other views
    assert torch.allclose(r.recon[:, 1], model.reconstruct({"x": x[:, 1]}).recon, atol=1e-5)
    # training on a multi-view batch folds the views into the batch axis
    model.train()
    batch = {"x": x, "valid": torch.ones(2, 3, 1, 32, 32, dtype=torch.bool)}
    assert torch.isfinite(model.loss(batch, model(batch))["loss"])


def test_presets_follow_the_paper_table():
    from dlp3d.core.models.registry import get_model_entry
    from dlp3d.core.presets import get_run_config

    assert get_model_entry("3d-dlp-d").kinds == ("rgbd",) and get_model_entry("2d-dlp").kinds == ("rgbd",)
    gs = get_run_config("3d-dlp-d", "generic-shapes-rgbd", "paper").model
    assert (gs.n_particles, gs.n_proposals, gs.beta_kl, gs.beta_f, gs.beta_obj) == (30, 64, 0.08, 0.005, 0.08)
    assert gs.fg_mults == (1, 4, 8) and gs.bg_mults == (1, 1, 1, 2, 4) and gs.base_channels == 32
    assert gs.encoding == "split" and gs.glimpse_size == 16
    mg = get_run_config("3d-dlp-d", "mimicgen-rgbd", "paper").model
    assert (mg.n_particles, mg.beta_kl, mg.beta_obj, mg.fg_mults) == (16, 0.02, 0.01, (1, 2, 4))
    from dlp3d.core.models.image.presets import paper_model_fields  # no RGB-D Scenes v2 RGB-D dataset yet

    uw = DLP3DDConfig(**paper_model_fields("rgbd-scenes-v2"))
    uw.validate()
    assert (uw.n_particles, uw.n_proposals, uw.glimpse_ratio, uw.offset_prior_std) == (64, 256, 0.125, 0.1)
    cpu = get_run_config("2d-dlp", "generic-shapes-rgbd", "cpu", ["model.n_particles=8"])
    assert cpu.model.n_particles == 8 and cpu.model_name == "2d-dlp"


def test_keypoint_chamfer_kl_hand_computed_and_fixed_prior():
    import math

    from dlp3d.core.models.image.losses import chamfer_kl

    mu_q = torch.tensor([[[0.0, 0.0]]])  # one posterior keypoint
    var_q = torch.full((1, 1, 2), 0.01)
    mu_p = torch.tensor([[[0.1, 0.0], [0.5, 0.5]]])  # two proposals
    var_p = torch.full((1, 2, 2), 0.04)

    def kl(d2):  # per axis: ½ (σq²/σp² + d²/σp² − 1 + ln σp² − ln σq²)
        return 0.5 * (0.01 / 0.04 + d2 / 0.04 - 1 + math.log(0.04) - math.log(0.01))

    near = kl(0.01) + kl(0.0)
    far = kl(0.25) + kl(0.25)
    # Σ_m min_k D (the near proposal) + Σ_k min_m D (each proposal to the only keypoint)
    assert math.isclose(float(chamfer_kl(mu_q, var_q, mu_p, var_p)), near + (near + far), rel_tol=1e-5)
    # with the default kp_prior="fixed" the SSM variances do not enter the KL (no incentive to flatten them)
    model = DLP3DD(_cfg()).train()
    torch.manual_seed(0)
    out = model(_batch())
    out2 = dict(out, proposal_var=out["proposal_var"] * 3.0)
    assert torch.equal(model.loss(_batch(), out)["kl_kp"], model.loss(_batch(), out2)["kl_kp"])
    ssm = DLP3DD(_cfg(kp_prior="ssm"))
    assert not torch.equal(ssm.loss(_batch(), out)["kl_kp"], ssm.loss(_batch(), out2)["kl_kp"])


def test_selection_is_most_certain_first_and_explores_only_with_a_temperature():
    from dlp3d.core.models.image.encoder import select_particles

    prop_var = torch.tensor([[[0.04, 0.04], [0.01, 0.01], [0.03, 0.03], [0.02, 0.02]]])
    off = torch.full((1, 4, 2), -20.0)  # negligible offset variance
    assert select_particles(prop_var, off, 2).tolist() == [[1, 3]]
    assert select_particles(prop_var, off, 2, temperature=0.0).tolist() == [[1, 3]]
    # τ > 0: Gumbel-top-M; with M = 1 the first pick has probability ∝ u^(−1/τ) (u = 0.08, 0.02, 0.06, 0.04)
    g = torch.Generator().manual_seed(0)
    n = 20000
    picks = torch.cat(
        [select_particles(prop_var.expand(n, -1, -1), off.expand(n, -1, -1), 1, 1.0, g) for _ in range(2)]
    )
    freq = torch.bincount(picks.flatten(), minlength=4).float() / picks.numel()
    u = torch.tensor([0.08, 0.02, 0.06, 0.04])
    assert torch.allclose(freq, (1 / u) / (1 / u).sum(), atol=0.01)
    cfg = _cfg(selection_temperature=1.0)
    model = DLP3DD(cfg).eval()  # eval mode: deterministic rule whatever τ
    x = torch.rand(2, 4, 32, 32)
    torch.manual_seed(1)
    a = model.encode(x).z_p
    torch.manual_seed(2)
    assert torch.equal(a, model.encode(x).z_p)
    with pytest.raises(Exception, match="selection_temperature"):
        _cfg(selection_temperature=-1.0).validate()


@pytest.mark.parametrize("cls, model_cls", [(DLP3DDConfig, DLP3DD), (DLP2DConfig, DLP2D)])
def test_transparency_warmup_keeps_particles_on_then_hands_off(cls, model_cls):
    """For ``transparency_warmup`` training passes z_t = 1 in the decoder (and with
    ``transparency_warmup_kl=false`` the z_t KL is left out of the total); the pass counter is part of the
    state, so a reloaded model continues the warm-up; eval mode and a config without the option are
    unaffected (same state-dict keys as before the option existed)."""
    torch.manual_seed(0)
    model = model_cls(_cfg(cls, transparency_warmup=2, transparency_warmup_kl=False)).train()
    batch = _batch()
    for step in range(3):
        out = model(batch)
        loss = model.loss(batch, out)
        if step < 2:
            assert torch.equal(out["z_t"], torch.ones_like(out["z_t"]))
            assert loss["kl_transparency"] > 0  # logged, but not in the total:
            assert torch.isclose(
                loss["kl"],
                loss["kl_kp"]
                + loss["kl_offset"]
                + loss["kl_scale"]
                + loss["kl_depth"]
                + model.cfg.beta_f * sum(v for k, v in loss.items() if k.startswith(("kl_f_", "kl_bg_"))),
            )
        else:
            assert (out["z_t"] < 1).all()
    assert int(model.train_steps) == 3
    again = model_cls(model.cfg)
    again.load_state_dict(model.state_dict())
    assert int(again.train_steps) == 3
    assert not (model.eval()(batch)["z_t"] == 1).all()
    plain = model_cls(_cfg(cls))
    assert "train_steps" not in plain.state_dict()
    assert _cfg(cls).hash() == _cfg(cls, transparency_warmup=0, transparency_warmup_kl=True).hash()


def test_alpha_bias_init_starts_glimpses_nearly_transparent():
    torch.manual_seed(0)
    model = DLP3DD(_cfg(alpha_bias_init=0.05)).eval()
    alpha = model(_batch())["patches"][:, :, 0]
    assert alpha.mean() < 0.12  # sigmoid(logit(0.05) + the conv's small weighted input)
    default = DLP3DD(_cfg()).eval()(_batch())["patches"][:, :, 0]
    assert 0.3 < default.mean() < 0.7
    assert _cfg().hash() == _cfg(alpha_bias_init=None).hash() != _cfg(alpha_bias_init=0.05).hash()
    with pytest.raises(Exception, match="alpha_bias_init"):
        _cfg(alpha_bias_init=1.5).validate()


def test_label_diagnostics_hand_computed_on_an_image():
    """The shared per-label diagnostics on a 4×4 image: background mask and coverage means over each group's
    pixels, and each particle's group read at its mean position (x indexes W, y = −1 is the top row)."""
    from dlp3d.core.models.common.diagnostics import label_diagnostics

    labels = torch.zeros(1, 4, 4, dtype=torch.long)
    labels[0, :2, :2] = 1  # object 1: the top-left 2×2
    m_bg = torch.full((1, 1, 4, 4), 0.25)
    m_bg[0, 0, :2, :2] = 0.75
    cover = 1.0 - m_bg[:, 0]
    z_p = torch.tensor([[[-1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]])  # top-left, bottom-right, bottom-left
    z_t = torch.tensor([[0.9, 0.2, 0.6]])
    d = label_diagnostics(m_bg, cover, z_p, z_t, labels, {"table": [0], "object1": [1], "robot": [2]}, near=0)
    assert d["diag/on"] == 2.0
    assert d["diag/object1/m_bg"] == pytest.approx(0.75) and d["diag/table/m_bg"] == pytest.approx(0.25)
    assert d["diag/object1/fg"] == pytest.approx(0.25) and d["diag/table/fg"] == pytest.approx(0.75)
    assert d["diag/object1/sel"] == pytest.approx(1 / 3) and d["diag/table/sel"] == pytest.approx(2 / 3)
    assert "diag/robot/m_bg" not in d and d["diag/robot/sel"] == 0.0 and "diag/empty/fg" not in d
    # a particle one pixel beside the object: background on its own pixel, the object with prefer_objects
    beside = torch.tensor([[[1.0 / 3.0, -1.0]]])  # x = column 2 of 0..3 (the object: columns 0-1)
    one = torch.tensor([[0.9]])
    strict = label_diagnostics(m_bg, cover, beside, one, labels, {"object1": [1]}, near=1.5)
    assert strict["diag/object1/sel"] == 0.0
    loose = label_diagnostics(
        m_bg, cover, beside, one, labels, {"object1": [1]}, near=1.5, prefer_objects=True
    )
    assert loose["diag/object1/sel"] == 1.0
    far = label_diagnostics(m_bg, cover, beside, one, labels, {"object1": [1]}, near=0.5, prefer_objects=True)
    assert far["diag/object1/sel"] == 0.0
    # box side: the median over the on particles (0 and 2) of their mean side; the off particle's is ignored
    side = torch.tensor([[[0.1, 0.3], [0.9, 0.9], [0.5, 0.5]]])
    sized = label_diagnostics(m_bg, cover, z_p, z_t, labels, box_side=side)
    assert sized["diag/box_side"] == pytest.approx(0.2)  # lower median of {0.2, 0.5}
    assert "diag/box_side" not in d  # only with box_side


@pytest.mark.parametrize("cls, model_cls", [(DLP3DDConfig, DLP3DD), (DLP2DConfig, DLP2D)])
def test_image_models_log_per_label_diagnostics(cls, model_cls):
    cfg = _cfg(cls)
    m = model_cls(cfg)
    b = _batch(s=cfg.image_size)
    labels = torch.zeros(2, cfg.image_size, cfg.image_size, dtype=torch.long)
    labels[:, 4:12, 4:12] = 1
    b["labels"] = labels
    out = m(b)
    d = m.diagnostics(b, out, {"table": [0], "object1": [1]})
    assert {"diag/on", "diag/table/m_bg", "diag/object1/fg", "diag/object1/sel"} <= set(d)
    manual = out["masks"].sum(1)[labels == 1].mean().item()
    assert d["diag/object1/fg"] == pytest.approx(manual)
    assert d["diag/table/sel"] + d["diag/object1/sel"] == pytest.approx(1.0)  # every pixel is labelled
    on = out["z_t"] > 0.5
    if on.any():
        assert d["diag/box_side"] == pytest.approx(out["z_s"].mean(-1)[on].median().item())
    assert m.diagnostics({"x": b["x"]}, out) == {}
    assert m.diagnostics({**b, "labels": labels[:, :8, :8]}, out) == {}  # labels at another size


def test_contrast_favours_the_glimpse_that_stands_out():
    """glimpse_contrast: centre pixels against the mean colour of the ring around them (hand-computed); with
    a contrast weight the selection keeps the salient proposal the uncertainty rule alone would drop."""
    from dlp3d.core.models.image.encoder import glimpse_contrast, select_particles

    uniform_dark = torch.full((3, 8, 8), 0.2)  # no contrast, however dark
    cube = torch.ones(3, 8, 8)  # a white table with a red 4×4 cube in the centre
    cube[1:, 2:6, 2:6] = 0.0
    edge = torch.ones(3, 8, 8)  # a vertical edge: left half black
    edge[:, :, :4] = 0.0
    c = glimpse_contrast(torch.stack([uniform_dark, cube, edge])[None])[0]
    assert c[0].item() == pytest.approx(1e-4)
    assert c[1].item() == pytest.approx(2.0 + 1e-4)  # red vs the white ring: 0² + 1² + 1²
    # edge: the ring is half black, half white (mean 0.5 per channel); every centre pixel is 0.5 away in
    # each of 3 channels
    assert c[2].item() == pytest.approx(3 * 0.25 + 1e-4)
    var = torch.full((1, 3, 2), 0.1)
    var[0, 0] = 0.09  # proposal 0 is the most certain
    zero = torch.full((1, 3, 2), -30.0)  # offset term ≈ 0
    contrast = torch.tensor([[1.0, 4.0, 2.0]])
    assert select_particles(var, zero, 1, offset_weight=0.0)[0].tolist() == [0]
    picked = select_particles(var, zero, 3, offset_weight=0.0, saliency=contrast, saliency_weight=1.0)
    assert picked[0].tolist() == [1, 2, 0]
    assert select_particles(var, zero, 3, offset_weight=0.0, saliency=contrast)[0].tolist() == [0, 1, 2]


def test_contrast_weight_default_keeps_the_hash_and_the_forward():
    from dlp3d.core.config import config_hash

    assert config_hash(_cfg()) == config_hash(_cfg(selection_contrast_weight=0.0))
    assert config_hash(_cfg(selection_contrast_weight=1.0)) != config_hash(_cfg())
    m = DLP3DD(_cfg(selection_contrast_weight=1.0)).eval()
    out = m(_batch())
    assert out["selected"].shape == (2, m.cfg.n_particles) and torch.isfinite(out["recon"]).all()


def test_residual_selection_scores_what_the_background_does_not_paint():
    """background_residual is Σ_c (x − bg)² against the background of the whole image (hand check against
    the model's own encoder and decoder); with a residual weight the forward runs and keeps M particles; the
    two saliency terms are exclusive."""
    from dlp3d.core.config import ConfigError

    m = DLP3DD(_cfg(selection_residual_weight=1.0)).eval()
    x = _batch()["x"]
    keep = torch.ones_like(x[:, :1])
    bg = torch.cat(
        [
            torch.sigmoid(m.bg_dec[br.name](m.bg_enc[br.name](x[:, list(br.in_channels)], keep)))
            for br in m.branches
        ],
        1,
    )
    xs = torch.cat([x[:, list(br.in_channels)] for br in m.branches], 1)
    assert torch.allclose(m.background_residual(x), (xs - bg).pow(2).sum(1, keepdim=True), atol=1e-6)
    out = m(_batch())
    assert out["selected"].shape == (2, m.cfg.n_particles) and torch.isfinite(out["recon"]).all()
    with pytest.raises(ConfigError, match="one saliency term"):
        _cfg(selection_residual_weight=1.0, selection_contrast_weight=1.0)


def test_max_scale_caps_the_box_side_for_glimpses_and_placement():
    """max_scale = 1 leaves sigmoid(z_s) alone (the paper's form, the old config hash); below 1 every box
    side, in the forward and when decoding given particles, is min(sigmoid(z_s), max_scale)."""
    assert _cfg().hash() == _cfg(max_scale=1.0).hash() != _cfg(max_scale=0.3).hash()
    torch.manual_seed(0)
    free = DLP3DD(_cfg()).eval()
    with torch.no_grad():  # open every box wide: scale logit centre + 2 → sigmoid ≈ 0.63
        free.attributes.head[-1].bias[4:6] = 2.0
    capped = DLP3DD(_cfg(max_scale=0.3)).eval()
    capped.load_state_dict(free.state_dict())
    b = _batch()
    out, out_c = free(b), capped(b)
    assert float(out["z_s"].min()) > 0.3  # the cap is active everywhere
    assert torch.allclose(out_c["z_s"], out["z_s"].clamp(max=0.3))
    # decoding given particles (their z_s in logit space) applies the same cap
    particles = capped.encode(b["x"])
    assert float(particles.scale.max()) <= 0.3 + 1e-6  # the encoded particles carry the capped box
    dec = capped.decode(particles)
    assert torch.allclose(dec["recon"], out_c["recon"], atol=1e-5)
    wide = particles.replace(z_s=particles.z_s + 5.0)  # particles from elsewhere (an edit, a plan)
    assert torch.allclose(capped.decode(wide)["recon"], dec["recon"], atol=1e-5)
    with pytest.raises(Exception, match="max_scale"):
        _cfg(max_scale=0.1).validate()  # below glimpse_ratio 0.25
