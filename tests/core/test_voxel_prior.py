"""Keypoint priors of the voxel models: K-means (appearance-aware and geometry-only) and the SSM ablations."""

import math

import pytest
import torch

from dlp3d.core.models.voxel.priors import (
    SSMPrior,
    kmeans_prior_occ,
    kmeans_prior_rgb,
    kmeans_proposals,
    lattice_proposals,
    rgb_to_lab,
    voxel_positions,
)

N = 24


def _grid(boxes, n=N):
    """boxes: list of ((z0, z1), (y0, y1), (x0, x1), rgb) -> x [1, 3, n, n, n], occ [1, 1, n, n, n]."""
    x = torch.zeros(1, 3, n, n, n)
    occ = torch.zeros(1, 1, n, n, n)
    for (z0, z1), (y0, y1), (x0, x1), c in boxes:
        x[0, :, z0:z1, y0:y1, x0:x1] = torch.tensor(c, dtype=torch.float32)[:, None, None, None]
        occ[0, :, z0:z1, y0:y1, x0:x1] = 1
    return x, occ


def _centre(zr, yr, xr, n=N):
    """Normalised (x, y, z) centre of a voxel box."""
    return torch.tensor([(xr[0] + xr[1]) / n - 1, (yr[0] + yr[1]) / n - 1, (zr[0] + zr[1]) / n - 1])


def _inside(p, zr, yr, xr, n=N, margin=0.0):
    lo = torch.tensor([2 * xr[0] / n - 1, 2 * yr[0] / n - 1, 2 * zr[0] / n - 1]) - margin
    hi = torch.tensor([2 * xr[1] / n - 1, 2 * yr[1] / n - 1, 2 * zr[1] / n - 1]) + margin
    return bool(((p >= lo) & (p <= hi)).all())


def test_lab_reference_values():
    lab = rgb_to_lab(torch.tensor([[1.0, 1.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    assert torch.allclose(lab[0], torch.tensor([100.0, 0.0, 0.0]), atol=0.05)
    assert torch.allclose(lab[1], torch.tensor([53.24, 80.09, 67.20]), atol=0.1)  # standard sRGB red
    assert torch.allclose(lab[2], torch.zeros(3), atol=1e-4)


def test_voxel_positions_convention():
    # index (d, h, w) = (1, 2, 3) in a (4, 5, 6) grid -> (x, y, z) = ((2*3+1)/6-1, (2*2+1)/5-1, (2*1+1)/4-1)
    idx = torch.tensor([1 * 30 + 2 * 6 + 3])
    assert torch.allclose(voxel_positions(idx, (4, 5, 6)), torch.tensor([[7 / 6 - 1, 0.0, 3 / 4 - 1]]))


def test_recovers_well_separated_coloured_clusters():
    boxes = [
        ((2, 6), (2, 6), (2, 6), (1.0, 0.1, 0.1)),
        ((2, 6), (16, 20), (3, 7), (0.1, 0.9, 0.1)),
        ((15, 19), (4, 8), (16, 20), (0.1, 0.2, 1.0)),
        ((16, 20), (17, 21), (15, 19), (0.9, 0.9, 0.2)),
    ]
    x, occ = _grid(boxes)
    prop = kmeans_prior_rgb(x, occ, 8, generator=torch.Generator().manual_seed(0))
    assert prop.kp.shape == (1, 8, 3) and prop.cov.shape == (1, 8, 3, 3)
    kp = prop.kp[0]
    for zr, yr, xr, _ in boxes:  # every object gets a proposal inside it
        assert any(_inside(k, zr, yr, xr) for k in kp), f"no proposal inside box {zr, yr, xr}"
    for k in kp:  # and no proposal sits in empty space between objects
        assert any(_inside(k, zr, yr, xr) for zr, yr, xr, _ in boxes), f"proposal {k} outside every object"
    assert torch.isfinite(prop.cov).all()
    eig = torch.linalg.eigvalsh(prop.cov[0])
    assert (eig > 0).all()  # ridge keeps covariances positive definite


def test_invariant_to_voxel_order():
    g = torch.Generator().manual_seed(1)
    centres = torch.tensor([[-0.6, -0.6, -0.6], [0.6, -0.5, 0.0], [0.0, 0.6, 0.6], [-0.5, 0.5, -0.2]])
    pos = (centres[:, None] + 0.03 * torch.randn(4, 300, 3, generator=g)).reshape(1, 1200, 3)
    col = torch.tensor([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9], [0.8, 0.8, 0.1]])
    lab = rgb_to_lab(col[:, None].expand(4, 300, 3).reshape(1, 1200, 3))
    feats = torch.cat([lab, pos], -1)
    w = lab[..., 0]
    valid = torch.ones(1, 1200, dtype=torch.bool)
    a = kmeans_proposals(pos, feats, w, valid, 4, generator=torch.Generator().manual_seed(0)).kp[0]
    perm = torch.randperm(1200, generator=g)
    b = kmeans_proposals(
        pos[:, perm],
        feats[:, perm],
        w[:, perm],
        valid[:, perm],
        4,
        generator=torch.Generator().manual_seed(5),
    ).kp[0]
    # same set of anchors (each within 0.02 of a distinct one of the other run), each at a true centre
    d = torch.cdist(a, b)
    assert torch.all(d.min(1).values < 0.02) and torch.all(d.min(0).values < 0.02)
    assert torch.all(torch.cdist(a, centres).min(1).values < 0.02)


def test_prefers_colour_boundaries_over_geometry():
    # two touching boxes, red (x in [6, 12)) and green (x in [12, 18)), both long along y: geometry alone
    # splits the block across y, the appearance-aware prior at the colour boundary x = 12.
    red, green = ((8, 12), (0, 24), (6, 12), (0.9, 0.1, 0.1)), ((8, 12), (0, 24), (12, 18), (0.1, 0.8, 0.1))
    x, occ = _grid([red, green])
    gen = torch.Generator().manual_seed(0)
    rgb = kmeans_prior_rgb(x, occ, 2, generator=gen).kp[0]
    geo = kmeans_prior_occ(occ, 2, generator=torch.Generator().manual_seed(0)).kp[0]

    def purity(kp):
        idx = torch.nonzero(occ[0, 0].reshape(-1)).squeeze(1)
        pos = voxel_positions(idx, (N, N, N))
        lab = (pos[:, 0] >= 0).long()  # green where x >= 0 (voxel 12 onwards)
        assign = torch.cdist(pos, kp).argmin(1)
        agree = (assign == lab).float().mean().item()
        return max(agree, 1 - agree)

    assert purity(rgb) > 0.95
    assert purity(geo) < 0.75
    assert _inside(rgb[rgb[:, 0].argmin()], *red[:3]) and _inside(rgb[rgb[:, 0].argmax()], *green[:3])


def test_empty_grid_gives_lattice_fallback():
    x = torch.zeros(2, 3, 16, 16, 16)
    occ = torch.zeros(2, 1, 16, 16, 16)
    p = kmeans_prior_rgb(x, occ, 10, fallback_var=1.0)
    assert p.kp.shape == (2, 10, 3)
    assert torch.allclose(p.kp, lattice_proposals(10, 2))
    assert torch.allclose(p.cov, torch.eye(3).expand(2, 10, 3, 3))
    po = kmeans_prior_occ(occ, 10)
    assert torch.allclose(po.kp, lattice_proposals(10, 2))
    # the lattice: 3^3 cell centres, first 10 in raster order (x fastest)
    assert torch.allclose(lattice_proposals(10, 1)[0, 1], torch.tensor([0.0, -2 / 3, -2 / 3]))
    # black-but-occupied voxels are invisible to the lightness-weighted prior: same fallback
    occ[:, :, 4:8, 4:8, 4:8] = 1
    assert torch.allclose(kmeans_prior_rgb(x, occ, 10).kp, lattice_proposals(10, 2))


def test_nearly_empty_grid_and_exact_k():
    x = torch.zeros(1, 3, 16, 16, 16)
    occ = torch.zeros(1, 1, 16, 16, 16)
    x[0, :, 3, 4, 5] = 0.7
    occ[0, :, 3, 4, 5] = 1
    p = kmeans_prior_rgb(x, occ, 64)
    assert p.kp.shape == (1, 64, 3)  # K exactly as configured, even with one voxel
    assert torch.isfinite(p.kp).all() and torch.isfinite(p.cov).all()
    v = voxel_positions(torch.tensor([3 * 256 + 4 * 16 + 5]), (16, 16, 16))[0]
    # the one non-empty cluster sits on the voxel and is the most confident
    best = p.cov[0].diagonal(dim1=-2, dim2=-1).sum(-1).argmin()
    assert torch.allclose(p.kp[0, best], v, atol=1e-5)
    po = kmeans_prior_occ(occ[:, :, :, :, :], 64)
    assert torch.isfinite(po.kp).all() and po.kp.shape == (1, 64, 3)


def test_deterministic_under_seed_and_batched():
    torch.manual_seed(0)
    x = (torch.rand(3, 3, 16, 16, 16) > 0.9).float() * torch.rand(3, 3, 16, 16, 16)
    occ = (x.sum(1, keepdim=True) > 0).float()
    a = kmeans_prior_rgb(x, occ, 12, generator=torch.Generator().manual_seed(3))
    b = kmeans_prior_rgb(x, occ, 12, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a.kp, b.kp) and torch.equal(a.cov, b.cov)
    torch.manual_seed(7)
    c = kmeans_prior_rgb(x, occ, 12)
    torch.manual_seed(7)
    d = kmeans_prior_rgb(x, occ, 12)
    assert torch.equal(c.kp, d.kp)  # global RNG path (what the trainer's RNG save/restore covers)


def test_ssm_raw_hand_value_and_learned_gradient():
    x = torch.zeros(1, 1, 8, 8, 8)
    x[0, 0, 1, 2, 3] = 5.0  # one hot voxel in patch (0, 0, 0) of a 2x2x2 tiling (4^3 patches)
    prior = SSMPrior(1, 8, raw=True)
    p = prior(x)
    assert p.kp.shape == (1, 8, 3)
    # patch 0: softmax over 64 voxels, one with logit 5
    wts = torch.ones(64)
    wts[1 * 16 + 2 * 4 + 3] = math.exp(5.0)
    wts = wts / wts.sum()
    coords = torch.stack(torch.meshgrid(torch.arange(4), torch.arange(4), torch.arange(4), indexing="ij"), -1)
    coords = coords.reshape(64, 3).float()
    xyz = torch.stack(
        [(2 * coords[:, 2] + 1) / 8 - 1, (2 * coords[:, 1] + 1) / 8 - 1, (2 * coords[:, 0] + 1) / 8 - 1], -1
    )
    assert torch.allclose(p.kp[0, 0], (wts[:, None] * xyz).sum(0), atol=1e-5)
    assert torch.allclose(p.kp[0, 7], torch.tensor([0.5, 0.5, 0.5]), atol=1e-5)  # uniform patch -> centre
    learned = SSMPrior(3, 8, raw=False, base_channels=4)
    xr = torch.rand(2, 3, 8, 8, 8)
    learned(xr).kp.sum().backward()
    assert all(q.grad is not None for q in learned.parameters())
    with pytest.raises(ValueError, match="too small"):
        SSMPrior(1, 27, raw=True)(torch.zeros(1, 1, 2, 9, 9))  # 3 patches of ceil(2/3) = 1: the last is empty
    with pytest.raises(ValueError, match="cube"):
        SSMPrior(1, 10, raw=True)


def test_ssm_uneven_tiling_ignores_padding():
    # 9 x 8 x 8 with k = 2: z splits 5 + 4. A uniform heatmap puts each patch's keypoint at the centre of its
    # real voxels; the padded 10th z-plane takes no weight (it would pull the second z-patch's centre to 7.5).
    x = torch.zeros(1, 1, 9, 8, 8)
    p = SSMPrior(1, 8, raw=True)(x)
    zc = [(2 * torch.arange(0, 5).float() + 1) / 9 - 1, (2 * torch.arange(5, 9).float() + 1) / 9 - 1]
    assert torch.allclose(p.kp[0, 0], torch.tensor([-0.5, -0.5, zc[0].mean().item()]), atol=1e-5)
    assert torch.allclose(p.kp[0, 4], torch.tensor([-0.5, -0.5, zc[1].mean().item()]), atol=1e-5)
    assert torch.allclose(p.cov[0, 4, 2, 2], ((zc[1] - zc[1].mean()) ** 2).mean() + 1e-4, atol=1e-6)
    # a hot voxel in the last, shorter patch of a 32³ grid with k = 3 (11 + 11 + 10)
    x = torch.zeros(1, 1, 32, 32, 32)
    x[0, 0, 31, 31, 31] = 50.0
    q = SSMPrior(1, 27, raw=True)(x)
    corner = (2 * 31 + 1) / 32 - 1
    assert torch.allclose(q.kp[0, 26], torch.full((3,), corner), atol=1e-4)
    learned = SSMPrior(3, 27, raw=False, base_channels=4)
    assert torch.isfinite(learned(torch.rand(1, 3, 32, 32, 32)).cov).all()


def test_kept_set_ties_broken_by_raster_order():
    # 10 voxels of one colour, N_keep 4: the kept set is the first 4 in raster order (equal L*: lower index
    # first), so the single proposal is their mean position, the same with or without the occupancy channel.
    n = 8
    x = torch.zeros(1, 3, n, n, n)
    occ = torch.zeros(1, 1, n, n, n)
    lin = torch.tensor([3, 9, 17, 40, 77, 100, 200, 301, 402, 511])
    x.reshape(1, 3, -1)[:, :, lin] = 0.5
    occ.reshape(1, 1, -1)[:, :, lin] = 1
    expect = voxel_positions(lin[:4], (n, n, n)).mean(0)
    for o in (occ, None):
        p = kmeans_prior_rgb(x, o, 1, n_keep=4, generator=torch.Generator().manual_seed(0))
        assert torch.allclose(p.kp[0, 0], expect, atol=1e-6)


def test_compact_and_sync_free_kept_sets_agree():
    # CPU path (candidates gathered first) and accelerator path (every voxel converted, no host sync): the
    # same kept voxels in the same raster order, with and without more candidates than N_keep
    from dlp3d.core.models.voxel.priors import _kept_voxels, _rgb_candidates

    torch.manual_seed(0)
    x = (torch.rand(2, 3, 12, 12, 12) > 0.6).float() * torch.rand(2, 3, 12, 12, 12)
    x[0, :, :4] = 0.5  # a slab of equal lightness: ties across the N_keep cut
    rgb = x.reshape(2, 3, -1)
    occ = (x.sum(1, keepdim=True) > 0).float()
    for nk in (100, 5000):
        for o in (occ, None):
            cand = _rgb_candidates(rgb, o, nk)
            a = _kept_voxels(rgb, cand, nk, compact=True)
            b = _kept_voxels(rgb, cand, nk, compact=False)
            for i in range(2):
                va, vb = a[2][i] > -0.5, b[2][i] > -0.5
                assert torch.equal(a[1][i][va], b[1][i][vb])  # same voxels, same order
                assert torch.allclose(a[0][i][va], b[0][i][vb], atol=1e-5)
