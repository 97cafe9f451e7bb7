"""The voxel model's options for robot scenes: M-of-K selection rule, static background, foreground-first
background schedule, compositing form, occupied-voxel weight, background init, per-label diagnostics."""

import pytest
import torch
from test_voxel_model import scene, tiny

from dlp3d.core.config import ConfigError, config_hash
from dlp3d.core.models.voxel.compositing import composite_occ_from_logsum, composite_rgb_from_sums
from dlp3d.core.models.voxel.losses import overlap_loss, rgb_recon_loss
from dlp3d.core.models.voxel.model import DLP3DVoxel
from dlp3d.core.models.voxel.priors import Proposals


def _fixed_prior(model, kp, cov):
    """Replaces the model's prior by fixed proposals (the selection test needs known traces)."""
    model.prior = lambda x, occ=None: Proposals(kp=kp, cov=cov)


@pytest.mark.parametrize("w", [0.0, 1.0])
def test_selection_rule_order_on_a_hand_built_scene(w):
    # 8 proposals: traces 0.001 … 0.008 (proposal k has trace (k + 1) / 1000), offset variances chosen so that
    # the paper's score (w = 1) prefers the LARGE-trace proposals: exp(offset_logvar) summed = 1 − k / 10
    cfg = tiny(n_proposals=8, n_particles=3, selection_offset_weight=w)
    m = DLP3DVoxel(cfg, (16, 16, 16)).eval()
    B, K = 1, 8
    kp = torch.linspace(-0.5, 0.5, K)[None, :, None].expand(B, K, 3).contiguous()
    tr = torch.arange(1, K + 1, dtype=torch.float32) / 1000.0
    cov = torch.diag_embed((tr / 3.0)[:, None].expand(K, 3))[None]
    _fixed_prior(m, kp, cov)
    head = m.attr_head
    orig = head.forward

    def forward(h):
        out = orig(h)
        var = (1.0 - torch.arange(K, dtype=torch.float32) / 10.0) / 3.0
        out["offset_logvar"] = var.log()[:, None].expand(K, 3).repeat(h.shape[0] // K, 1)
        return out

    head.forward = forward
    enc = m._encode(scene(B=1)["x"], None)
    got = sorted(enc["selected"][0].tolist())
    # w = 0: the three smallest traces (0, 1, 2); w = 1: trace + (1 − k/10) is smallest for the largest k
    assert got == ([0, 1, 2] if w == 0.0 else [5, 6, 7])


def test_spread_selection_hand_computed():
    from dlp3d.core.models.common.selection import select_spread

    # five proposals on a line; the three best scores sit within 0.2 of each other
    pos = torch.tensor([[[0.0], [0.1], [0.2], [1.0], [1.5]]])
    score = torch.tensor([[0.1, 0.2, 0.3, 0.5, 0.4]])
    assert select_spread(score, pos, 3, 0.0).tolist() == [[0, 1, 2]]  # the plain rule: 3 smallest scores
    # radius 0.25: after 0, proposals 1 and 2 are suppressed, so 4 (0.4) and 3 (0.5) come next
    assert select_spread(score, pos, 3, 0.25).tolist() == [[0, 4, 3]]
    # fewer than M unsuppressed: the suppressed ones fill up in score order
    assert select_spread(score, pos, 5, 0.25).tolist() == [[0, 4, 3, 1, 2]]
    with pytest.raises(ValueError, match="6 of 5"):
        select_spread(score, pos, 6, 0.25)


def test_spread_selection_keeps_the_model_particles_apart():
    # 8 proposals, traces rising with k; 0..3 sit at one point (one "cube"), 4..7 spread out: the plain rule
    # keeps 0, 1, 2 (all on the cube); with a radius, one particle on the cube and then the next best others
    K = 8
    kp = torch.tensor(
        [[0.0, 0.0, 0.0]] * 4 + [[0.6, 0.0, 0.0], [-0.6, 0.0, 0.0], [0.0, 0.6, 0.0], [0.0, -0.6, 0.0]]
    )
    tr = torch.arange(1, K + 1, dtype=torch.float32) / 1000.0
    cov = torch.diag_embed((tr / 3.0)[:, None].expand(K, 3))[None]
    got = {}
    for r in (0.0, 0.25):
        cfg = tiny(n_proposals=K, n_particles=3, selection_offset_weight=0.0, selection_min_distance=r)
        m = DLP3DVoxel(cfg, (16, 16, 16)).eval()
        _fixed_prior(m, kp[None], cov)
        got[r] = m._encode(scene(B=1)["x"], None)["selected"][0].tolist()
    assert got[0.0] == [0, 1, 2] and got[0.25] == [0, 4, 5]
    assert config_hash(tiny(selection_min_distance=0.25)) != config_hash(tiny())
    with pytest.raises(ConfigError, match="selection_min_distance"):
        tiny(selection_min_distance=-1.0).validate()


def test_static_background_zeroes_z_bg_and_its_kl():
    m = DLP3DVoxel(tiny(static_background=True), (16, 16, 16))
    b = scene()
    out = m(b)
    assert torch.equal(out["particles"].z_bg, torch.zeros_like(out["particles"].z_bg))
    assert m.loss(b, out)["kl_bg"].item() == 0.0
    # the decoded background is the same volume for every sample, whatever the input
    b2 = scene(shift=3)
    m.eval()
    bg1, bg2 = m(b)["bg"], m(b2)["bg"]
    assert torch.allclose(bg1, bg2)


def test_background_schedule_warmup_then_ramp():
    m = DLP3DVoxel(tiny(bg_warmup=3, bg_ramp=4), (16, 16, 16))
    seen = []
    for _ in range(9):  # r at passes 0..8: 0, 0, 0, 1/5, 2/5, 3/5, 4/5, 1, 1
        seen.append(float(m.bg_factor()))
        m.train_steps += 1
    assert seen == pytest.approx([0, 0, 0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.0])
    # during the warm-up the background paints nothing: recon = (1 − m_bg) c_obj exactly
    m.train_steps.zero_()
    out = m(scene())
    assert torch.equal(out["bg"], torch.zeros_like(out["bg"]))
    step = DLP3DVoxel(tiny(bg_warmup=2), (16, 16, 16))
    assert [float(step.bg_factor())] == [0.0]
    step.train_steps += 2
    assert float(step.bg_factor()) == 1.0
    assert DLP3DVoxel(tiny(), (16, 16, 16)).bg_factor() is None


def test_background_schedule_scales_occupancy():
    ell = torch.tensor([0.0])  # π_bg = 0.5
    zero = torch.zeros(1)
    p, _ = composite_occ_from_logsum(zero, ell, bg_factor=torch.tensor(0.4))
    assert p.item() == pytest.approx(0.2)
    p1, _ = composite_occ_from_logsum(zero, ell)
    assert p1.item() == pytest.approx(0.5)
    m = DLP3DVoxel(tiny(variant="occ", bg_warmup=5), (16, 16, 16))
    b = scene()
    b["x"] = b["occ"].clone()
    out = m(b)
    assert torch.equal(out["bg_mask"], torch.zeros_like(out["bg_mask"]))


def test_authors_compositing_form():
    sa = torch.tensor([0.25])[:, None]
    sar = torch.tensor([[0.25 * 0.8]])  # one particle, alpha 0.25, colour 0.8
    bg = torch.tensor([[0.4]])
    paper, m_bg = composite_rgb_from_sums(sa, sar, bg)
    authors, _ = composite_rgb_from_sums(sa, sar, bg, scale_objects=False)
    assert m_bg.item() == pytest.approx(0.75)
    assert paper.item() == pytest.approx(0.75 * 0.4 + 0.25 * 0.8)
    assert authors.item() == pytest.approx(0.75 * 0.4 + 0.8)
    m = DLP3DVoxel(tiny(composite="authors"), (16, 16, 16))
    assert torch.isfinite(m.loss(scene(), m(scene()))["loss"])


def test_occupied_weight_multiplies_occupied_voxels_only():
    x = torch.zeros(1, 3, 1, 1, 2)
    occ = torch.tensor([1.0, 0.0]).reshape(1, 1, 1, 1, 2)
    x_hat = torch.full_like(x, 0.5)  # error 0.25 per channel on both voxels
    base = rgb_recon_loss(x_hat, x, occ, use_chroma=False, lambda_chroma=0.0)["mse"].item()
    w = rgb_recon_loss(x_hat, x, occ, use_chroma=False, lambda_chroma=0.0, occupied_weight=20.0)["mse"]
    assert base == pytest.approx(6 * 0.25)
    assert w.item() == pytest.approx(3 * 0.25 * 20 + 3 * 0.25)
    with pytest.raises(ValueError, match="occupied_weight"):
        rgb_recon_loss(x_hat, x, None, use_chroma=False, lambda_chroma=0.0, occupied_weight=2.0)


def test_overlap_loss_hand_computed():
    # voxel 1: two particles at 0.5 and 0.25 -> (0.75)^2 - (0.25 + 0.0625) = 2 * 0.5 * 0.25 = 0.25
    # voxel 2: one particle at 0.8 -> 0 (a single owner costs nothing); voxel 3: empty -> 0
    a = torch.tensor([[0.5, 0.25], [0.8, 0.0], [0.0, 0.0]])  # [voxel, particle]
    sum_a = a.sum(1).reshape(1, 1, 1, 1, 3)
    sum_a2 = a.pow(2).sum(1).reshape(1, 1, 1, 1, 3)
    assert overlap_loss(sum_a, sum_a2).item() == pytest.approx(0.25)
    # averaged over the batch: a second sample without overlap halves it
    both = overlap_loss(torch.cat([sum_a, sum_a * 0 + 0.8]), torch.cat([sum_a2, sum_a2 * 0 + 0.64]))
    assert both.item() == pytest.approx(0.125)


def test_overlap_loss_ownership_form_is_a_share_on_occupied_voxels():
    from dlp3d.core.models.voxel.losses import OWNERSHIP_EPS

    # voxel 1: an even split (w = 0.5, 0.5) -> 1 − 0.5 = 0.5; voxel 2: one owner -> 0; voxel 3 the same split
    # but not occupied -> ignored
    a = torch.tensor([[1.0, 1.0], [0.9, 0.0], [1.0, 1.0]])
    occ = torch.tensor([1.0, 1.0, 0.0]).reshape(1, 1, 1, 1, 3)
    sa, sa2 = a.sum(1).reshape(1, 1, 1, 1, 3), a.pow(2).sum(1).reshape(1, 1, 1, 1, 3)
    got = overlap_loss(sa, sa2, occ, "ownership").item()
    assert got == pytest.approx(2.0 / (4.0 + OWNERSHIP_EPS))
    # scale-free: the same split at a tenth of the density costs about the same (only ε differs), where the
    # alpha form falls 100×
    faint = overlap_loss(sa * 0.1, sa2 * 0.01, occ, "ownership").item()
    assert faint == pytest.approx(0.02 / (0.04 + OWNERSHIP_EPS)) and faint > 0.7 * got
    assert overlap_loss(sa * 0.1, sa2 * 0.01).item() == pytest.approx(overlap_loss(sa, sa2).item() / 100)
    with pytest.raises(ValueError, match="occ"):
        overlap_loss(sa, sa2, None, "ownership")


@pytest.mark.parametrize("variant", ["rgb", "occ"])
def test_overlap_term_matches_the_dense_particle_fields(variant):
    # the scattered Σ ᾱ, Σ ᾱ² give the same L_overlap as the per-particle placed fields, and the term enters
    # the total with its weight; weight 0 (the paper) leaves the loss bitwise as before
    kw = dict(variant=variant)
    b = scene()
    if variant == "occ":
        b = {"x": b["occ"], "occ": b["occ"], "labels": b["labels"]}
    torch.manual_seed(0)
    m0 = DLP3DVoxel(tiny(**kw), (16, 16, 16)).eval()
    torch.manual_seed(0)
    m1 = DLP3DVoxel(tiny(beta_overlap=0.5, **kw), (16, 16, 16)).eval()
    out0, out1 = m0(b), m1(b)
    t0, t1 = m0.loss(b, out0), m1.loss(b, out1)
    assert "overlap" not in t0
    full = m1.decode(out1["particles"])
    dense = full["masks"]  # occ: z_t·π_m per particle
    if variant == "rgb":  # masks = (1 − m_bg)·ᾱ_m/Σ ᾱ, so ᾱ_m = masks / (1 − m_bg) · Σ ᾱ
        dense = full["masks"] / (1.0 - full["bg_mask"]).clamp(min=1e-12) * out1["fg_cover"]
    ref = (dense.sum(1).pow(2) - dense.pow(2).sum(1)).clamp(min=0).reshape(dense.shape[0], -1).sum(1).mean()
    assert t1["overlap"].item() == pytest.approx(ref.item(), rel=1e-4)
    m2 = DLP3DVoxel(tiny(beta_overlap=0.5, overlap_form="ownership", **kw), (16, 16, 16)).eval()
    m2.load_state_dict(m1.state_dict())
    t2 = m2.loss(b, m2(b))
    s2 = dense.sum(1).pow(2)
    own = (b["occ"][:, 0] * (s2 - dense.pow(2).sum(1)).clamp(min=0) / (s2 + 1e-2)).flatten(1).sum(1).mean()
    assert t2["overlap"].item() == pytest.approx(own.item(), rel=1e-4) and own.item() > 0
    # particles compete through their masks, not by switching off: z_t gets no gradient from the term
    ov = t1["overlap"]  # eval mode: z_t is the Beta mean, still a function of the head
    z_t = out1["particles"].z_t
    g = torch.autograd.grad(ov, z_t, allow_unused=True, retain_graph=True)[0]
    assert g is None or torch.count_nonzero(g) == 0
    g_dec = torch.autograd.grad(ov, next(m1.particle_dec.parameters()), allow_unused=True)[0]
    assert g_dec is not None and torch.count_nonzero(g_dec) > 0
    assert t1["overlap"].item() > 0
    assert t1["loss"].item() == pytest.approx(t0["loss"].item() + 0.5 * t1["overlap"].item(), rel=1e-5)
    assert torch.equal(out0["recon"], out1["recon"])
    with pytest.raises(ConfigError, match="beta_overlap"):
        tiny(beta_overlap=-1.0).validate()


def test_background_init_std_and_kl_weight():
    m = DLP3DVoxel(tiny(bg_out_init_std=0.005), (16, 16, 16))
    w = m.bg_dec.out_conv.weight
    assert 0.003 < w.std().item() < 0.007 and torch.equal(
        m.bg_dec.out_conv.bias, torch.zeros_like(w[:, 0, 0, 0, 0])
    )
    cfg = tiny(beta_kl_bg=0.5)
    assert cfg.kl_bg_weight == 0.5 and tiny().kl_bg_weight == tiny().beta_f
    with pytest.raises(ConfigError, match="beta_kl_bg"):
        tiny(beta_kl_bg=-1.0).validate()
    with pytest.raises(ConfigError, match="selection_offset_weight"):
        tiny(selection_offset_weight=-1.0).validate()
    # the KL weight of z_bg is the one configured: the KL term moves by (0.5 − β_f)·kl_bg
    torch.manual_seed(0)
    m0 = DLP3DVoxel(tiny(), (16, 16, 16))
    torch.manual_seed(0)
    m1 = DLP3DVoxel(cfg, (16, 16, 16))
    b = scene()
    torch.manual_seed(1)
    t0 = m0.loss(b, m0(b))
    torch.manual_seed(1)
    t1 = m1.loss(b, m1(b))
    assert torch.equal(t0["kl_bg"], t1["kl_bg"]) and t0["kl_bg"].item() > 0
    want = (0.5 - cfg.beta_f) * t0["kl_bg"]
    assert (t1["kl"] - t0["kl"]).item() == pytest.approx(want.item(), rel=1e-3)


def test_new_fields_keep_old_config_hashes():
    # every new field's default reproduces the old behaviour, so existing checkpoints and results stay valid
    from dlp3d.core.config import config_hash

    cfg = tiny()
    legacy = {
        k: v
        for k, v in cfg.to_dict().items()
        if k
        not in (
            "selection_offset_weight",
            "static_background",
            "bg_warmup",
            "bg_ramp",
            "bg_out_init_std",
            "composite",
            "beta_kl_bg",
            "occupied_weight",
            "beta_overlap",
        )
    }
    assert config_hash(cfg) == config_hash(type(cfg).from_dict(legacy))
    assert config_hash(tiny(selection_offset_weight=0.0)) != config_hash(cfg)


def test_label_diagnostics_per_group():
    m = DLP3DVoxel(tiny(bg_warmup=100), (16, 16, 16))
    b = scene(B=1)
    lab = b["labels"]
    lab[b["occ"][:, 0] > 0] = 0
    lab[:, 3:7, 3:7, 3:7] = 1  # the first box is object 1
    out = m(b)
    d = m.diagnostics(b, out, {"table": [0], "object1": [1], "robot": [9]})
    for k in ("diag/on", "diag/empty/fg", "diag/table/m_bg", "diag/object1/fg", "diag/object1/sel"):
        assert k in d, k
    assert "diag/robot/m_bg" not in d and d["diag/robot/sel"] == 0.0  # absent group: no NaN
    manual = out["fg_cover"][0, 0][lab[0] == 1].mean().item()
    assert d["diag/object1/fg"] == pytest.approx(manual)
    assert 0.0 <= d["diag/table/sel"] + d["diag/object1/sel"] <= 1.0
    on = out["particles"].z_t > 0.5
    if on.any():  # the box side is the placement half-extent (normalised units: the grid spans 2)
        side = torch.sigmoid(out["particles"].z_s).clamp(1e-3, m.cfg.max_scale).mean(-1)[on].median()
        assert d["diag/box_side"] == pytest.approx(side.item())
    assert m.diagnostics({"x": b["x"]}, out) == {}


def test_posterior_init_prior_starts_at_the_priors_log_variance():
    import math

    cfg = tiny(posterior_init="prior")
    m = DLP3DVoxel(cfg, (16, 16, 16))
    att = m.attr_head(torch.zeros(3, cfg.hidden_dim))  # zero features: the final layer's biases
    lin = [mod for mod in m.attr_head.mlp.modules() if isinstance(mod, torch.nn.Linear)][-1]
    want_off, want_sc = 2 * math.log(cfg.offset_prior_std), 2 * math.log(cfg.scale_prior_std)
    assert torch.allclose(lin.bias[3:6], torch.full((3,), want_off))
    assert torch.allclose(lin.bias[9:12], torch.full((3,), want_sc))
    assert att["offset_logvar"].mean().item() < want_off + 1.0
    d = DLP3DVoxel(tiny(), (16, 16, 16)).attr_head(torch.zeros(3, 32))
    assert abs(d["offset_logvar"].mean().item()) < 1.0  # the default: ≈ 0


def test_cpu_preset_for_robot_frames_applies_the_robot_fields_over_the_defaults():
    from dlp3d.core.models.voxel.presets import presets

    rgb = presets("cpu", "mimicgen", "rgb").model
    occ = presets("cpu", "mimicgen-occ", "occ").model
    shapes = presets("cpu", "generic-shapes-rgb", "rgb").model
    assert (rgb.n_particles, rgb.n_proposals, rgb.selection_offset_weight) == (12, 16, 0.0)
    assert rgb.static_background and rgb.occupied_weight == 20.0 and rgb.alpha_bias_init == 0.3
    assert (occ.n_particles, occ.n_proposals) == (12, 16)
    assert occ.static_background and occ.occupied_weight != 20.0
    assert shapes.n_particles == 12 and not shapes.static_background


def _slab_and_cube(R=16):
    """A grey 'table' slab (z layers 0-1, every x, y) and a small red cube above one corner: ``x [1, 3, R³]``
    and ``occ [1, 1, R³]`` (layout [B, C, D, H, W] with D = z)."""
    x = torch.zeros(1, 3, R, R, R)
    x[:, :, 0:2] = 0.5
    x[:, 0, 3:6, 2:5, 2:5] = 1.0
    occ = (x.sum(1, keepdim=True) > 0).float()
    return x, occ


def test_residual_prior_moves_proposals_off_what_the_background_explains():
    from dlp3d.core.models.voxel.priors import kmeans_prior_rgb

    x, occ = _slab_and_cube()
    cube = torch.zeros(16, 16, 16, dtype=torch.bool)
    cube[3:6, 2:5, 2:5] = True

    def on_cube(p):  # proposals whose nearest voxel centre is a cube voxel
        idx = ((p.kp[0] + 1) / 2 * 16 - 0.5).round().long().clamp(0, 15)  # (x, y, z) -> (W, H, D)
        return int(cube[idx[:, 2], idx[:, 1], idx[:, 0]].sum())

    g = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    plain = kmeans_prior_rgb(x, occ, 8, generator=g())
    # a residual that is 0 on the slab (the background paints it) and 1 on the cube
    res = torch.zeros(1, 1, 16, 16, 16)
    res[:, :, 3:6, 2:5, 2:5] = 1.0
    weighted = kmeans_prior_rgb(x, occ, 8, generator=g(), voxel_weight=res + 1e-3)
    assert (
        on_cube(plain) <= 2 and on_cube(weighted) >= 5
    )  # unweighted, the slab's 512 voxels outweigh the cube's 27
    # the model computes the residual against its learned static background: one that paints the slab grey
    cfg = tiny(static_background=True, prior_residual_floor=1e-3, n_proposals=8, n_particles=4)
    m = DLP3DVoxel(cfg, (16, 16, 16)).eval()
    with torch.no_grad():
        m.bg_dec.out_conv.weight.zero_()
        m.bg_dec.out_conv.bias.zero_()  # sigmoid(0) = 0.5: grey everywhere
    r = m.background_residual(x)
    assert torch.allclose(r[:, :, 0:2], torch.zeros_like(r[:, :, 0:2]))
    assert torch.allclose(r[:, :, 3:6, 2:5, 2:5], torch.full((1, 1, 3, 3, 3), 0.75))  # (1-.5)²+2·(0-.5)²
    assert on_cube(m.prior(x, occ)) >= 5
    with pytest.raises(ConfigError, match="prior_residual_floor"):
        tiny(prior_residual_floor=1e-3).validate()  # needs the static background
    assert config_hash_of(tiny()) == config_hash_of(tiny(prior_residual_floor=None))


def config_hash_of(cfg):
    from dlp3d.core.config import config_hash

    return config_hash(cfg)


def test_height_profile_background_paints_one_value_per_height_layer():
    """bg_profile='height': the background is the volume decoder's output averaged over the horizontal axes
    (H, W), so every column of a layer is the same; the default hashes as before the field existed."""
    vol = DLP3DVoxel(tiny(static_background=True), (16, 16, 16)).eval()
    torch.manual_seed(0)
    hgt = DLP3DVoxel(tiny(static_background=True, bg_profile="height"), (16, 16, 16)).eval()
    hgt.load_state_dict(vol.state_dict())
    z0 = torch.zeros(1, tiny().d_bg)
    full, layers = vol._background(z0), hgt._background(z0)
    assert torch.allclose(layers, full.mean(dim=(-2, -1), keepdim=True).expand_as(full))
    assert torch.equal(layers[..., 3, 5], layers[..., 11, 2]) and not torch.equal(
        full[..., 3, 5], full[..., 11, 2]
    )
    out = hgt(scene(B=1))
    assert torch.allclose(out["bg"], out["bg"][..., :1, :1].expand_as(out["bg"]))
    assert config_hash(tiny()) == config_hash(tiny(bg_profile="volume"))
    assert config_hash(tiny(bg_profile="height")) != config_hash(tiny())
