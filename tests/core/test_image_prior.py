"""SSM keypoint prior of the image particle models: spatial softmax, patch layout, global mapping."""

import pytest
import torch
from torch import nn

from dlp3d.core.models.image.prior import PatchSSMPrior, patch_centres, patchify, spatial_softmax


def _blob(h, w, cx, cy, sigma=0.6):
    ys, xs = torch.meshgrid(torch.arange(h).float(), torch.arange(w).float(), indexing="ij")
    return torch.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * sigma**2))


def test_single_bright_blob_gives_its_centre_and_a_small_variance():
    h = w = 16
    cx, cy = 11.0, 4.0  # pixel indices (column, row)
    heat = 40.0 * _blob(h, w, cx, cy)[None]
    mu, var = spatial_softmax(heat)
    expect = torch.tensor([(2 * cx + 1) / w - 1, (2 * cy + 1) / h - 1])
    assert torch.allclose(mu[0], expect, atol=1e-3)
    assert (var[0] < 0.01).all() and (var[0] > 0).all()
    # a flat heatmap has the centre and the variance of a uniform grid: (n² − 1) / (3 n²) per axis
    mu0, var0 = spatial_softmax(torch.zeros(1, h, w))
    assert torch.allclose(mu0, torch.zeros(1, 2), atol=1e-6)
    assert torch.allclose(var0, torch.full((1, 2), (h * h - 1) / (3 * h * h)), atol=1e-6)
    assert (var[0] < var0[0] / 20).all()


def test_spatial_softmax_rejects_wrong_rank():
    with pytest.raises(ValueError, match=r"\[N, h, w\]"):
        spatial_softmax(torch.zeros(2, 1, 4, 4))


def test_patchify_is_row_major_and_patch_centres_match():
    x = torch.arange(2 * 1 * 8 * 8, dtype=torch.float32).reshape(2, 1, 8, 8)
    p = patchify(x, 4)  # [2 * 4, 1, 4, 4]
    assert p.shape == (8, 1, 4, 4)
    assert torch.equal(p[1, 0], x[0, 0, 0:4, 4:8])  # patch row 0, column 1
    assert torch.equal(p[2, 0], x[0, 0, 4:8, 0:4])  # patch row 1, column 0
    assert torch.equal(p[4 + 3, 0], x[1, 0, 4:8, 4:8])
    c = patch_centres(2, 2)
    assert torch.allclose(c, torch.tensor([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]]))


def test_prior_maps_patch_keypoints_to_global_coordinates():
    prior = PatchSSMPrior(1, 8, 4)
    conv = nn.Conv2d(1, 1, 1)
    with torch.no_grad():
        conv.weight.fill_(60.0)
        conv.bias.zero_()
    prior.cnn = conv  # heatmap = 60 · image: the keypoint of each patch is its brightest pixel
    img = torch.zeros(1, 1, 32, 32)
    img[0, 0, 5, 20] = 1.0  # row 5, column 20: patch row 0, patch column 2
    img[0, 0, 30, 1] = 1.0  # patch row 3, column 0
    mu, var = prior(img)
    assert mu.shape == (1, 16, 2) and var.shape == (1, 16, 2)
    k = 0 * 4 + 2
    assert torch.allclose(mu[0, k], torch.tensor([(2 * 20 + 1) / 32 - 1, (2 * 5 + 1) / 32 - 1]), atol=1e-4)
    k2 = 3 * 4 + 0
    assert torch.allclose(mu[0, k2], torch.tensor([(2 * 1 + 1) / 32 - 1, (2 * 30 + 1) / 32 - 1]), atol=1e-4)
    # a patch with a peak is much more certain than an empty (flat) one, and variances are in global units
    assert var[0, k].sum() < 1e-4
    flat = (8 * 8 - 1) / (3 * 8 * 8) / 4**2
    assert torch.allclose(var[0, 5], torch.full((2,), flat), atol=1e-6)
    # every proposal stays inside its own patch
    centres = patch_centres(4, 4)
    assert ((mu[0] - centres).abs() <= 1 / 4 + 1e-6).all()


def test_uniform_patch_is_the_least_certain_proposal_whatever_the_weights():
    """Replicate padding: a uniform patch gives an exactly flat heatmap (the maximal unimodal variance) for
    any CNN weights; a patch holding an object is more certain. (With zero padding the border alone makes
    a uniform patch look certain — the failure of our first 3D-DLP-D cpu run.)"""
    torch.manual_seed(0)
    prior = PatchSSMPrior(4, 8, 8)
    img = torch.full((1, 4, 16, 16), 0.3)
    img[0, :3, 2:5, 10:13] = torch.tensor([0.9, 0.1, 0.8])[:, None, None]  # a small object in patch (0, 1)
    img[0, 3, 2:5, 10:13] = 0.2
    with torch.no_grad():
        _, var = prior(img)
    flat = (8 * 8 - 1) / (3 * 8 * 8) / 2**2
    for k in (0, 2, 3):
        assert torch.allclose(var[0, k], torch.full((2,), flat), rtol=1e-4)
    assert var[0, 1].sum() < var[0, 0].sum()
