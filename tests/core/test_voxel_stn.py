"""Trilinear 3D STN: glimpses from the shared volume, compact-support window placement == dense placement."""

import torch

from dlp3d.core.models.voxel.stn import (
    box_mask,
    canonical_grid,
    extract_glimpses,
    place_dense,
    place_windows,
    scatter_windows,
    window_size,
)


def test_glimpse_samples_voxel_centres_exactly():
    # a glimpse centred on a voxel-aligned box whose side equals g voxels samples the voxels themselves
    vol = torch.rand(2, 3, 16, 16, 16)
    g = 4
    # box covering voxels [4, 8) on every axis: centre (2*6)/16 - 1 = -0.25, half-extent g/16 = 0.25
    c = torch.full((2, 1, 3), -0.25)
    s = torch.full((2, 1, 3), 0.25)
    out = extract_glimpses(vol, c, s, g)
    assert out.shape == (2, 1, 3, g, g, g)
    assert torch.allclose(out[:, 0], vol[:, :, 4:8, 4:8, 4:8], atol=1e-6)
    # x indexes W: moving the centre along x by one voxel (2/16) shifts the W window
    c2 = c.clone()
    c2[..., 0] += 2 / 16
    assert torch.allclose(extract_glimpses(vol, c2, s, g)[:, 0], vol[:, :, 4:8, 4:8, 5:9], atol=1e-6)


def test_glimpses_do_not_copy_the_volume_per_particle():
    # many particles, one grid_sample over [B, K*g, g, g, 3]: memory of the output only
    vol = torch.rand(1, 3, 32, 32, 32)
    K, g = 64, 8
    c = torch.rand(1, K, 3) * 2 - 1
    out = extract_glimpses(vol, c, 0.25, g)
    assert out.shape == (1, K, 3, g, g, g)
    # each glimpse equals an independent per-particle crop
    for k in (0, 17, 63):
        single = extract_glimpses(vol, c[:, k : k + 1], 0.25, g)[:, 0]
        assert torch.allclose(out[:, k], single, atol=1e-6)


def test_glimpse_placement_round_trip():
    # place a patch at a voxel-aligned box of side P voxels, then cut the same glimpse: identity
    P = 4
    patch = torch.rand(1, 1, 2, P, P, P)
    c = torch.tensor([[[-0.25, 0.25, 0.0]]])  # W voxels 4..8, H voxels 8..12, D voxels 6..10 of 16
    s = torch.full((1, 1, 3), 0.25)
    shape = (16, 16, 16)
    pw = place_windows(patch, c, s, shape, max_scale=0.5)
    canvas = scatter_windows(pw.values, pw.index, shape)
    assert torch.allclose(canvas[0, :, 6:10, 8:12, 4:8], patch[0, 0], atol=1e-6)
    back = extract_glimpses(canvas, c, s, P)
    assert torch.allclose(back[0, 0], patch[0, 0], atol=1e-6)
    # compact support: nothing outside the box (+ one patch cell of trilinear fall-off)
    outside = canvas.clone()
    outside[:, :, 5:11, 7:13, 3:9] = 0
    assert outside.abs().max() == 0


def test_window_placement_equals_dense_placement():
    torch.manual_seed(0)
    B, M, C, P = 2, 6, 4, 8
    shape = (12, 16, 20)  # non-cubic
    patches = torch.rand(B, M, C, P, P, P, requires_grad=True)
    centers = (torch.rand(B, M, 3) * 2.4 - 1.2).requires_grad_()  # some partly outside the grid
    scales = (torch.rand(B, M, 3) * 0.48 + 0.02).requires_grad_()
    pw = place_windows(patches, centers, scales, shape, max_scale=0.5)
    win = window_size(shape, 0.5, P)
    assert pw.values.shape == (B, M, C, win[0] * win[1] * win[2])
    assert win[0] * win[1] * win[2] < 12 * 16 * 20  # it touches fewer voxels than the grid
    local = scatter_windows(pw.values, pw.index, shape, per_particle=True)
    dense = place_dense(patches, centers, scales, shape)
    assert torch.allclose(local, dense, atol=1e-6)
    summed = scatter_windows(pw.values, pw.index, shape)
    assert torch.allclose(summed, dense.sum(1), atol=1e-5)
    # gradients agree too
    w = torch.randn_like(dense)
    g_local = torch.autograd.grad((local * w).sum(), (patches, centers, scales))
    g_dense = torch.autograd.grad((dense * w).sum(), (patches, centers, scales))
    for a, b in zip(g_local, g_dense):
        assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)


def test_box_mask():
    c = torch.tensor([[[-0.25, -0.25, -0.25], [0.5, 0.5, 0.5]]])
    s = torch.full((1, 2, 3), 0.25)
    m = box_mask(c, s, torch.tensor([[True, False]]), (16, 16, 16), 0.5)
    ref = torch.zeros(1, 1, 16, 16, 16)
    ref[:, :, 4:8, 4:8, 4:8] = 1
    assert torch.equal(m, ref)


def test_canonical_grid_order():
    g = canonical_grid((2, 3, 4))
    assert g.shape == (2, 3, 4, 3)
    assert torch.allclose(g[0, 0, :, 0], torch.tensor([-0.75, -0.25, 0.25, 0.75]))  # x along W
    assert torch.allclose(g[:, 0, 0, 2], torch.tensor([-0.5, 0.5]))  # z along D


def test_separable_glimpses_equal_grid_sample():
    # one scale for all particles: the separable window path == grid_sample, values and position gradients
    from dlp3d.core.models.voxel.stn import extract_glimpses_grid_sample

    torch.manual_seed(0)
    vol = torch.rand(2, 3, 12, 16, 20)  # non-cubic
    c = (torch.rand(2, 5, 3) * 2.4 - 1.2).requires_grad_()  # some partly outside the grid
    for s, g in ((0.25, 4), (0.4, 6), (0.9, 5)):
        a = extract_glimpses(vol, c, s, g)
        b = extract_glimpses_grid_sample(vol, c, s, g)
        assert a.shape == b.shape == (2, 5, 3, g, g, g)
        assert torch.allclose(a, b, atol=1e-6)
        w = torch.randn_like(a)
        ga = torch.autograd.grad((a * w).sum(), c)[0]
        gb = torch.autograd.grad((b * w).sum(), c)[0]
        assert torch.allclose(ga, gb, atol=1e-4, rtol=1e-4)


def test_box_mask_equals_dense_test():
    torch.manual_seed(1)
    shape = (12, 16, 20)
    c = torch.rand(2, 7, 3) * 2.4 - 1.2
    s = torch.rand(2, 7, 3) * 0.5 + 1e-3
    act = torch.rand(2, 7) > 0.3
    m = box_mask(c, s, act, shape, 0.5)
    q = canonical_grid(shape)  # [D, H, W, 3] voxel centres (x, y, z)
    inside = ((q[None, None] - c[:, :, None, None, None]).abs() <= s[:, :, None, None, None]).all(-1)
    ref = (inside & act[:, :, None, None, None]).any(1, keepdim=True).float()
    assert torch.equal(m, ref)
