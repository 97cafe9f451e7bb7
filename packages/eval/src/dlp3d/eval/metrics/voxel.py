"""Voxel reconstruction metrics: masked PSNR and occupancy IoU (per sample).

All functions take batched tensors ``[B, C, D, H, W]`` and return one value per sample, ``[B]`` float64 on the
input's device. They are vectorised over the batch (no Python loops over samples or voxels).
"""

from __future__ import annotations

import torch

__all__ = [
    "RGB_OCCUPANCY_THRESHOLD",
    "PROB_OCCUPANCY_THRESHOLD",
    "PSNR_MAX_DB",
    "masked_psnr",
    "predicted_occupancy",
    "iou",
]

#: A predicted RGB voxel counts as occupied where ``‖RGB‖₂ > 0.1`` (the authors' convention).
RGB_OCCUPANCY_THRESHOLD = 0.1
#: A predicted occupancy probability counts as occupied where ``p > 0.5``.
PROB_OCCUPANCY_THRESHOLD = 0.5
#: PSNR of a perfect reconstruction is capped here (MSE floored at 10^-10).
PSNR_MAX_DB = 100.0


def _check_voxels(name: str, t: torch.Tensor, channels: int | None = None) -> None:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(t).__name__}")
    if t.ndim != 5:
        raise ValueError(f"{name}: expected voxels [B, C, D, H, W], got shape {tuple(t.shape)}")
    if channels is not None and t.shape[1] != channels:
        raise ValueError(f"{name}: expected {channels} channel(s), got shape {tuple(t.shape)}")
    if t.numel() == 0:
        raise ValueError(f"{name}: empty grid, shape {tuple(t.shape)}")
    if not torch.isfinite(t).all():
        raise ValueError(f"{name}: contains NaN or inf")


def masked_psnr(pred: torch.Tensor, target: torch.Tensor, occ: torch.Tensor) -> torch.Tensor:
    """PSNR over ground-truth-occupied voxels, peak 1, one value per sample.

    ``MSE_b = Σ_{v: occ_b(v)=1} Σ_c (pred_b(c, v) − target_b(c, v))² / (N_b · C)`` with ``N_b`` the number of
    occupied voxels of sample ``b`` and ``C`` the channels; ``PSNR_b = 10 · log10(1 / MSE_b)``.
    The MSE is floored at 10⁻¹⁰ (PSNR ≤ 100 dB); a sample with no occupied voxel gives NaN (undefined; the
    protocol counts and excludes such samples).

    pred, target: ``[B, C, D, H, W]`` in [0, 1];  occ: ``[B, 1, D, H, W]`` ground-truth occupancy in {0, 1}.
    Returns ``[B]`` float64.
    """
    _check_voxels("pred", pred)
    _check_voxels("target", target, pred.shape[1])
    _check_voxels("occ", occ, 1)
    if pred.shape != target.shape or occ.shape[2:] != pred.shape[2:] or occ.shape[0] != pred.shape[0]:
        raise ValueError(
            f"masked_psnr: shapes differ: pred {tuple(pred.shape)}, target {tuple(target.shape)}, "
            f"occ {tuple(occ.shape)}"
        )
    m = (occ > 0.5).to(torch.float64)
    se = ((pred.double() - target.double()) ** 2 * m).flatten(1).sum(1)
    n = m.flatten(1).sum(1) * pred.shape[1]
    mse = (se / n.clamp_min(1)).clamp_min(10 ** (-PSNR_MAX_DB / 10))
    out = 10.0 * torch.log10(1.0 / mse)
    return torch.where(n > 0, out, torch.full_like(out, float("nan")))


def predicted_occupancy(recon: torch.Tensor, occupancy_prob: torch.Tensor | None = None) -> torch.Tensor:
    """Binary predicted occupancy ``[B, 1, D, H, W]`` (bool).

    - If the model gives an occupancy probability (``occupancy_prob [B, 1, ...]``, or ``recon`` itself has one
      channel, as for occupancy-voxel models): occupied where ``p > 0.5``.
    - Otherwise (RGB-voxel models, ``recon [B, 3, ...]``): occupied where ``‖RGB‖₂ > 0.1``.
    """
    if occupancy_prob is not None:
        _check_voxels("occupancy_prob", occupancy_prob, 1)
        return occupancy_prob > PROB_OCCUPANCY_THRESHOLD
    _check_voxels("recon", recon)
    if recon.shape[1] == 1:
        return recon > PROB_OCCUPANCY_THRESHOLD
    if recon.shape[1] != 3:
        raise ValueError(f"recon: expected 1 (occupancy) or 3 (RGB) channels, got shape {tuple(recon.shape)}")
    return recon.norm(dim=1, keepdim=True) > RGB_OCCUPANCY_THRESHOLD


def iou(pred_occ: torch.Tensor, gt_occ: torch.Tensor) -> torch.Tensor:
    """Intersection over union of binary occupancy grids, one value per sample.

    pred_occ: ``[B, 1, D, H, W]`` bool (see :func:`predicted_occupancy`); gt_occ: ``[B, 1, D, H, W]`` in
    {0, 1} (ground-truth occupancy channel, occupied where > 0.5). ``|P ∩ G| / |P ∪ G|``; both empty → 1.
    Returns ``[B]`` float64.
    """
    _check_voxels("gt_occ", gt_occ, 1)
    if pred_occ.shape != gt_occ.shape:
        raise ValueError(f"iou: shapes differ: pred {tuple(pred_occ.shape)}, gt {tuple(gt_occ.shape)}")
    p = pred_occ.bool().flatten(1)
    g = (gt_occ > 0.5).flatten(1)
    inter = (p & g).sum(1).double()
    union = (p | g).sum(1).double()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))
