"""Reconstruction losses of the baselines: exactly the terms of the 3D-DLP model of the same modality.

* RGB voxels (as 3D-DLP-VC): Σ_u ‖x̂ − x‖² + λ_chroma Σ_u m(u) ‖Ĉ(u) − C(u)‖², m = ground-truth occupancy
  (``batch['occ']``) — the voxel model's own functions from ``dlp3d.core.models.voxel.losses``.
* Occupancy voxels (as 3D-DLP-V): positive-weighted BCE (α = (1 − f)/f from the batch) + λ_dice soft Dice,
  again the voxel model's functions.
* RGB-D (as 3D-DLP-D, ``dlp3d.core.models.image.losses``): Σ (x_rgb − x̂_rgb)² + λ_D Σ valid · (x_D − x̂_D)².

Every term is summed over voxels/pixels/channels and averaged over the batch (the DLP convention), so the
VAE's β means the same thing as 3D-DLP's β_KL. Terms are returned separately, with their total as ``rec``.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from dlp3d.baselines.common.views import fold_views

__all__ = ["rgbd_loss", "reconstruction_loss", "valid_mask"]


def rgbd_loss(
    recon: torch.Tensor, x: torch.Tensor, *, depth_weight: float = 1.0, valid: torch.Tensor | None = None
) -> dict[str, torch.Tensor]:
    """``recon``, ``x`` ``[B, 4, H, W]``; ``valid [B, 1, H, W]`` masks the depth term (None = every pixel).

    The same reductions as ``image_dlp_losses``' ``rec_rgb``/``rec_depth`` (sum per image, batch mean).
    """
    recon, x = recon.float(), x.float()
    rec_rgb = ((recon[:, :3] - x[:, :3]) ** 2).sum((1, 2, 3)).mean()
    err = (recon[:, 3:4] - x[:, 3:4]) ** 2
    if valid is not None:
        err = err * valid.to(err.dtype)
    rec_depth = err.sum((1, 2, 3)).mean()
    return {"rec_rgb": rec_rgb, "rec_depth": rec_depth, "rec": rec_rgb + depth_weight * rec_depth}


def valid_mask(batch: dict[str, Any], like: torch.Tensor) -> torch.Tensor | None:
    """``batch['valid']`` folded like the input (``[B·V, 1, H, W]``), or None when absent."""
    v = batch.get("valid")
    if not isinstance(v, torch.Tensor):
        return None
    v, _ = fold_views(v, 2)
    if v.shape != (like.shape[0], 1, *like.shape[2:]):
        raise ValueError(f"batch['valid'] shape {tuple(batch['valid'].shape)} does not match batch['x']")
    return v


def reconstruction_loss(
    modality: str, batch: dict[str, Any], out: dict[str, torch.Tensor], cfg: Any
) -> dict[str, torch.Tensor]:
    """Reconstruction terms for ``modality`` (``rgb_voxels``/``occ_voxels``/``rgbd``) of a forward output.

    ``out['recon']`` is the reconstruction in the input's layout (views folded into the batch for RGB-D);
    occupancy also needs ``out['logits']``. ``cfg`` provides ``lambda_chroma``, ``lambda_dice``, ``dice_eps``.
    """
    from dlp3d.core.models.voxel import losses as vl  # the 3D-DLP voxel losses (same terms, same reductions)

    if modality == "rgbd":
        x, _ = fold_views(batch["x"].float(), 2)
        return rgbd_loss(out["recon"], x, valid=valid_mask(batch, x))
    if modality == "rgb_voxels":
        return vl.rgb_recon_loss(
            out["recon"],
            batch["x"],
            batch["occ"],
            use_chroma=cfg.lambda_chroma > 0,
            lambda_chroma=cfg.lambda_chroma,
        )
    if modality == "occ_voxels":
        logits = out["logits"].float()
        return vl.occ_recon_loss(
            torch.sigmoid(logits),
            F.logsigmoid(-logits),
            batch["x"],
            kind="bce_dice",
            lambda_dice=cfg.lambda_dice,
            dice_eps=cfg.dice_eps,
        )
    raise ValueError(f"unknown modality {modality!r}")
