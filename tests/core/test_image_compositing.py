"""Depth-ordered compositing against hand-computed values, and the STN glimpse/placement round trip."""

import math

import torch
import torch.nn.functional as F

from dlp3d.core.models.image.compositing import EPS, composite
from dlp3d.core.models.image.stn2d import box_masks, extract_glimpses, place_glimpses


def _sig(v):
    return 1.0 / (1.0 + math.exp(-v))


def test_two_overlapping_particles_hand_computed():
    # one pixel, two particles, one colour channel
    alpha = torch.tensor([1.0, 0.5]).reshape(1, 2, 1, 1, 1)
    colour = torch.tensor([0.9, 0.2]).reshape(1, 2, 1, 1, 1)
    z_t = torch.tensor([[1.0, 0.8]])
    z_c = torch.tensor([[-1.0, 2.0]])  # particle 0 in front
    bg = torch.full((1, 1, 1, 1), 0.4)
    out = composite(alpha, colour, z_t, z_c, bg)
    a0, a1 = 1.0 * 1.0, 0.8 * 0.5
    s0, s1 = a0 * _sig(1.0), a1 * _sig(-2.0)
    w0, w1 = s0 / (s0 + s1 + EPS), s1 / (s0 + s1 + EPS)
    fg0, fg1 = w0 * a0, w1 * a1
    bg_mask = 1 - fg0 - fg1
    expect = bg_mask * 0.4 + fg0 * 0.9 + fg1 * 0.2
    assert math.isclose(float(out["recon"]), expect, rel_tol=1e-6)
    assert torch.allclose(out["masks"].flatten(), torch.tensor([fg0, fg1]), atol=1e-7)
    assert math.isclose(float(out["bg_mask"]), bg_mask, rel_tol=1e-6)
    # swapping the composition order puts particle 1 in front: its weight grows
    out2 = composite(alpha, colour, z_t, z_c.flip(1), bg)
    assert out2["masks"].flatten()[1] > out["masks"].flatten()[1]


def test_lone_opaque_particle_covers_background_and_empty_pixel_shows_it():
    alpha = torch.zeros(1, 1, 1, 1, 2)
    alpha[..., 0] = 1.0
    colour = torch.full((1, 1, 3, 1, 2), 0.7)
    bg = torch.full((1, 3, 1, 2), 0.1)
    out = composite(alpha, colour, torch.ones(1, 1), torch.zeros(1, 1), bg)
    assert torch.allclose(out["recon"][..., 0], torch.full((1, 3, 1), 0.7), atol=1e-4)
    assert torch.allclose(out["recon"][..., 1], torch.full((1, 3, 1), 0.1))
    # a switched-off particle (z_t = 0) leaves the background
    off = composite(alpha, colour, torch.zeros(1, 1), torch.zeros(1, 1), bg)
    assert torch.allclose(off["recon"], bg)


def test_masks_and_background_form_a_partition_of_unity():
    g = torch.Generator().manual_seed(0)
    alpha = torch.rand(2, 5, 1, 6, 7, generator=g)
    colour = torch.rand(2, 5, 3, 6, 7, generator=g)
    z_t, z_c = torch.rand(2, 5, generator=g), torch.randn(2, 5, generator=g)
    bg = torch.rand(2, 3, 6, 7, generator=g)
    out = composite(alpha, colour, z_t, z_c, bg)
    total = out["masks"].sum(1, keepdim=True) + out["bg_mask"]
    assert torch.allclose(total, torch.ones_like(total), atol=1e-6)
    assert (out["masks"] >= 0).all() and (out["bg_mask"] >= -1e-6).all()
    # the result does not depend on the order of the particles
    perm = torch.tensor([3, 0, 4, 1, 2])
    out_p = composite(alpha[:, perm], colour[:, perm], z_t[:, perm], z_c[:, perm], bg)
    assert torch.allclose(out_p["recon"], out["recon"], atol=1e-6)
    assert torch.allclose(out_p["masks"], out["masks"][:, perm], atol=1e-7)


def test_glimpse_round_trip_exact_when_pixel_aligned(monkeypatch):
    torch.manual_seed(0)
    img = torch.rand(2, 3, 16, 16)
    # glimpse of 8 px covering half the image side, centred on a pixel boundary: glimpse pixels = image pixels
    pos = torch.tensor([[[0.0, 0.0], [-0.5, 0.25]]]).expand(2, 2, 2).contiguous()
    scale = torch.full((2, 2, 2), 0.5)
    calls = []
    real = F.grid_sample

    def counting(inp, grid, **kw):
        calls.append((tuple(inp.shape), tuple(grid.shape)))
        return real(inp, grid, **kw)

    monkeypatch.setattr(F, "grid_sample", counting)
    gl = extract_glimpses(img, pos, scale, 8)
    # one sampling call on the shared image (never repeated per particle), grid [B, N·g, g, 2]
    assert calls == [((2, 3, 16, 16), (2, 16, 8, 2))]
    assert gl.shape == (2, 2, 3, 8, 8)
    assert torch.allclose(gl[:, 0], img[:, :, 4:12, 4:12], atol=1e-6)
    assert torch.allclose(gl[:, 1], img[:, :, 6:14, 0:8], atol=1e-6)
    placed = place_glimpses(gl, pos, scale, 16, 16)
    assert placed.shape == (2, 2, 3, 16, 16)
    box = box_masks(pos, scale, 16, 16)[:, :, None]
    assert torch.allclose(placed * box, img[:, None] * box, atol=1e-6)
    assert (placed * (1 - box)).abs().max() == 0  # compact support: zero padding outside the box
