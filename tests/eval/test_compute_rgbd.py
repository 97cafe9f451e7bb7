"""compute_metrics on RGB-D: RGB-only models are scored on colour; depth PSNR uses valid pixels only."""

import math

import torch

from dlp3d.core.models.base import ReconOutput
from dlp3d.eval.metrics.compute import compute_metrics, psnr_masked


def _batch(B=2, H=16, W=16):
    x = torch.rand(B, 4, H, W)
    valid = torch.ones(B, 1, H, W, dtype=torch.bool)
    valid[:, :, :4] = False
    return {
        "x": x,
        "valid": valid,
        "depth": 0.5 + x[:, 3:4] * (2.0 - 0.5),
        "near": torch.full((B,), 0.5),
        "far": torch.full((B,), 2.0),
    }


def test_psnr_masked_hand_computed():
    pred = torch.zeros(1, 1, 2, 2)
    target = torch.tensor([[[[0.1, 0.0], [9.0, 9.0]]]])  # invalid pixels carry huge errors
    valid = torch.tensor([[[[True, True], [False, False]]]])
    # MSE over valid pixels = (0.01 + 0) / 2 = 0.005 -> 10 log10(200)
    assert math.isclose(psnr_masked(pred, target, valid).item(), 10 * math.log10(200.0), rel_tol=1e-6)
    assert torch.isnan(psnr_masked(pred, target, torch.zeros_like(valid))).all()


def test_invalid_depth_pixels_do_not_affect_depth_psnr():
    b = _batch()
    rec = b["x"].clone()
    rec[:, 3:4, :4] = 1 - rec[:, 3:4, :4]  # wrong only where depth is invalid
    m = compute_metrics(b, ReconOutput(recon=rec), "rgbd")
    assert (m["psnr_depth"] >= 99.0).all()  # perfect on valid pixels (100 dB cap)
    assert (m["depth_rmse_m"] < 1e-6).all()


def test_rgb_only_model_scored_on_colour_only():
    b = _batch()
    m = compute_metrics(b, ReconOutput(recon=b["x"][:, :3].clone()), "rgbd")
    assert set(m) == {"psnr", "ssim", "lpips"}
    assert (m["psnr"] >= 99.0).all() and (m["ssim"] > 0.999).all()
