"""Image reconstruction metrics (per image): PSNR, SSIM and metric depth error.

Images are ``[B, C, H, W]`` float in [0, 1] (RGB) as in the dataset contract; every function returns ``[B]``.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["psnr", "ssim", "depth_error", "SSIM_CONVENTION"]

PSNR_MAX_DB = 100.0

#: The one SSIM convention used everywhere (Wang et al. 2004 as implemented by scikit-image).
SSIM_CONVENTION = (
    "skimage.metrics.structural_similarity on the RGB image (channel_axis=-1, SSIM averaged over the three "
    "channels), gaussian_weights=True, sigma=1.5 (11×11 window), use_sample_covariance=False, "
    "data_range=1.0, "
    "K1=0.01, K2=0.03"
)


def _check_images(name: str, t: torch.Tensor, channels: int | None = None) -> None:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if t.ndim != 4:
        raise ValueError(f"{name}: expected images [B, C, H, W], got shape {tuple(t.shape)}")
    if channels is not None and t.shape[1] != channels:
        raise ValueError(f"{name}: expected {channels} channel(s), got shape {tuple(t.shape)}")
    if t.numel() == 0:
        raise ValueError(f"{name}: empty image, shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name}: contains NaN or inf")


def psnr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``10 · log10(1 / MSE)`` per image, MSE over all pixels and channels, peak 1 (capped at 100 dB).

    pred, target: ``[B, C, H, W]`` in [0, 1]. Returns ``[B]`` float64.
    """
    _check_images("pred", pred)
    _check_images("target", target, pred.shape[1])
    if pred.shape != target.shape:
        raise ValueError(f"psnr: shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")
    mse = ((pred.double() - target.double()) ** 2).flatten(1).mean(1)
    return 10.0 * torch.log10(1.0 / mse.clamp_min(10 ** (-PSNR_MAX_DB / 10)))


def ssim(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Structural similarity per image, in the convention :data:`SSIM_CONVENTION`.

    pred, target: ``[B, 3, H, W]`` RGB in [0, 1], H and W ≥ 11 (the Gaussian window). Returns ``[B]`` float64
    (on the CPU: scikit-image computes it).
    """
    from skimage.metrics import structural_similarity

    _check_images("pred", pred)
    _check_images("target", target, pred.shape[1])
    if pred.shape != target.shape:
        raise ValueError(f"ssim: shapes differ: {tuple(pred.shape)} vs {tuple(target.shape)}")
    if min(pred.shape[-2:]) < 11:
        raise ValueError(
            f"ssim: images must be at least 11×11 pixels (Gaussian window), got {tuple(pred.shape)}"
        )
    p = pred.detach().double().clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy()
    t = target.detach().double().clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy()
    vals = [
        structural_similarity(
            t[i],
            p[i],
            channel_axis=-1,
            data_range=1.0,
            gaussian_weights=True,
            sigma=1.5,
            use_sample_covariance=False,
        )
        for i in range(p.shape[0])  # scikit-image works on one image at a time
    ]
    return torch.from_numpy(np.asarray(vals, dtype=np.float64))


def depth_error(
    pred_depth: torch.Tensor, gt_depth: torch.Tensor, valid: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Metric depth error over valid pixels, per image.

    pred_depth, gt_depth: ``[B, 1, H, W]`` metres; valid: ``[B, 1, H, W]`` bool (finite, positive ground-truth
    depth). Returns ``{"depth_rmse_m": [B], "depth_mae_m": [B]}`` float64 (NaN: image without valid pixel).
    """
    _check_images("pred_depth", pred_depth, 1)
    if gt_depth.shape != pred_depth.shape or valid.shape != pred_depth.shape:
        raise ValueError(
            f"depth_error: shapes differ: pred {tuple(pred_depth.shape)}, gt {tuple(gt_depth.shape)}, "
            f"valid {tuple(valid.shape)}"
        )
    v = valid.bool() & torch.isfinite(gt_depth) & (gt_depth > 0)
    err = torch.where(
        v,
        pred_depth.double() - torch.nan_to_num(gt_depth.double()),
        torch.zeros((), dtype=torch.float64, device=pred_depth.device),
    )
    n = v.flatten(1).sum(1).double()
    nan = torch.full_like(n, float("nan"))
    rmse = torch.where(n > 0, (err.flatten(1) ** 2).sum(1).div(n.clamp_min(1)).sqrt(), nan)
    mae = torch.where(n > 0, err.flatten(1).abs().sum(1).div(n.clamp_min(1)), nan)
    return {"depth_rmse_m": rmse, "depth_mae_m": mae}
