"""Which metrics a reconstruction is scored with, by dataset kind, and one call that computes them all.

| dataset kind | metrics (per sample) |
|---|---|
| RGB voxels (``x [B, 3, D, H, W]``) | ``masked_psnr``, ``iou``, ``fg_ari`` (if the model has entity masks) |
| occupancy voxels (``x [B, 1, D, H, W]``) | ``iou``, ``fg_ari`` |
| RGB-D (``x [B, 4, H, W]``, multi-view ``[B, V, 4, H, W]``) | ``psnr``, ``ssim``, ``lpips`` (on RGB),
  ``psnr_depth`` (normalised depth, valid pixels only), ``depth_rmse_m``, ``depth_mae_m``, ``fg_ari`` |

Labelled RGB-D scenes (instance labels: 0 background, 1..K objects, the robot's label in robot scenes) also
get the colour PSNR of each region, so a low ``psnr`` can be traced to the part of the scene that limits it:
``psnr_objects`` (the task objects), ``psnr_robot`` (robot scenes) and ``psnr_background`` (label 0).

Multi-view samples are scored per view and averaged over views. RGB-only models (2D-DLP:
``recon [B, 3, H, W]``) on RGB-D data are scored on colour only (no depth metrics).
"""

from __future__ import annotations

import torch

from .ari import foreground_ari, object_recall
from .image import depth_error, psnr, ssim
from .perceptual import lpips
from .voxel import iou, masked_psnr, predicted_occupancy

__all__ = ["compute_metrics", "metric_names", "region_psnr", "scene_regions", "HIGHER_IS_BETTER"]

HIGHER_IS_BETTER = {
    "masked_psnr": True,
    "iou": True,
    "psnr": True,
    "ssim": True,
    "lpips": False,
    "psnr_depth": True,
    "depth_rmse_m": False,
    "depth_mae_m": False,
    "fg_ari": True,
    "fg_ari_objects": True,
    "object_recall": True,
    "psnr_objects": True,
    "psnr_robot": True,
    "psnr_background": True,
}


def metric_names(kind: str, channels: int) -> list[str]:
    """The metrics reported for a dataset of this kind (``fg_ari`` only when the model has entity masks)."""
    if kind == "voxels":
        return ["masked_psnr", "iou", "fg_ari"] if channels == 3 else ["iou", "fg_ari"]
    if kind == "rgbd":
        return ["psnr", "ssim", "lpips", "psnr_depth", "depth_rmse_m", "depth_mae_m", "fg_ari"]
    raise ValueError(f"unknown dataset kind {kind!r} (expected 'voxels' or 'rgbd')")


def _decomposition(out, labels: torch.Tensor | None, robot_label: int | None) -> dict[str, torch.Tensor]:
    """``fg_ari`` (every labelled instance, the robot included), ``object_recall`` (task objects only) and,
    where the scene has a robot, ``fg_ari_objects`` (the robot's voxels left out)."""
    em = getattr(out, "entity_masks", None)
    if em is None or labels is None:
        return {}
    if labels.shape[1:] != em.shape[2:]:
        return {}  # masks at another resolution than the labels: not scored
    bg = getattr(out, "bg_mask", None)
    res = {"fg_ari": foreground_ari(em.float(), labels, bg)}
    objects = labels if robot_label is None else labels.masked_fill(labels == robot_label, 0)
    if robot_label is not None:
        res["fg_ari_objects"] = foreground_ari(em.float(), objects, bg)
    res["object_recall"] = object_recall(em.float(), objects)
    return res


def psnr_masked(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``10 · log10(1 / MSE)`` per image with the MSE over ``valid`` pixels only (peak 1, capped at 100 dB).

    pred, target: ``[B, C, H, W]``; valid: ``[B, 1, H, W]`` bool (every channel of a valid pixel counts). An
    image with no valid pixel gives NaN.
    """
    v = valid.to(pred.dtype).double()
    err = ((pred.double() - target.double()) ** 2 * v).flatten(1).sum(1)
    n = v.flatten(1).sum(1) * pred.shape[1]
    mse = torch.where(n > 0, err / n.clamp_min(1), torch.full_like(err, float("nan")))
    return 10.0 * torch.log10(1.0 / mse.clamp_min(1e-10))


def scene_regions(labels: torch.Tensor, robot_label: int | None) -> dict[str, torch.Tensor]:
    """The regions of a labelled scene as boolean masks shaped like ``labels``: ``objects`` (labels ≥ 1 but
    the robot), ``background`` (label 0: table, floor, walls) and, with a ``robot_label``, ``robot``."""
    robot = labels == robot_label if robot_label is not None else torch.zeros_like(labels, dtype=torch.bool)
    regions = {"objects": (labels >= 1) & ~robot, "background": labels == 0}
    if robot_label is not None:
        regions["robot"] = robot
    return regions


def region_psnr(
    rgb_p: torch.Tensor, rgb_t: torch.Tensor, labels: torch.Tensor, robot_label: int | None
) -> dict[str, torch.Tensor]:
    """Colour PSNR per scene region (:func:`scene_regions`): ``psnr_objects``, ``psnr_background`` and, with
    a ``robot_label``, ``psnr_robot``. ``rgb_* [B, 3, H, W]``, ``labels [B, H, W]``; ``[B]`` each, NaN for an
    image without that region."""
    lab = labels.to(rgb_p.device).unsqueeze(1)
    return {f"psnr_{k}": psnr_masked(rgb_p, rgb_t, m) for k, m in scene_regions(lab, robot_label).items()}


@torch.no_grad()
def compute_metrics(batch: dict, out, kind: str, robot_label: int | None = None) -> dict[str, torch.Tensor]:
    """Per-sample metrics ``{name: [B] float64, CPU}`` of a collated ``batch`` and its reconstruction ``out``.

    ``kind`` is the dataset kind (``"voxels"`` or ``"rgbd"``); ``robot_label`` the robot's instance label in
    robot scenes (its voxels / pixels are left out of ``fg_ari_objects`` and ``object_recall``). For RGB-voxel
    models the predicted occupancy is
    ``out.occupancy`` (a probability, thresholded at 0.5) when the output carries one, else ``‖RGB‖₂ > 0.1``.
    """
    x = batch["x"]
    rec = out.recon.to(x.device).float()
    rgb_only = (
        kind == "rgbd"
        and rec.shape[-3] == 3
        and rec.shape[:-3] == x.shape[:-3]
        and (rec.shape[-2:] == x.shape[-2:])
    )  # an RGB-only model (2D-DLP) on RGB-D data: scored on colour, no depth metrics
    if rec.shape != x.shape and not rgb_only:
        raise ValueError(f"reconstruction shape {tuple(rec.shape)} differs from the input x {tuple(x.shape)}")
    res: dict[str, torch.Tensor] = {}
    if kind == "voxels":
        occ = batch["occ"].to(x.device)
        if x.shape[1] == 3:
            res["masked_psnr"] = masked_psnr(rec.clamp(0, 1), x, occ)
        occ_prob = getattr(out, "occupancy", None)
        res["iou"] = iou(
            predicted_occupancy(rec, occ_prob.to(x.device) if occ_prob is not None else None), occ
        )
        res.update(_decomposition(out, batch.get("labels"), robot_label))
    elif kind == "rgbd":
        multi = x.ndim == 5
        B = x.shape[0]

        def flat(t):
            return t.flatten(0, 1) if multi else t

        xi, ri = flat(x), flat(rec)
        rgb_p, rgb_t = ri[:, :3].clamp(0, 1), xi[:, :3]
        res["psnr"] = psnr(rgb_p, rgb_t)
        res["ssim"] = ssim(rgb_p, rgb_t)
        res["lpips"] = lpips(rgb_p, rgb_t)
        valid = flat(batch["valid"]).bool().to(x.device)
        labels = batch.get("labels")
        if labels is not None and flat(labels).shape[-2:] == rgb_t.shape[-2:]:
            res.update(region_psnr(rgb_p, rgb_t, flat(labels), robot_label))
        if rgb_only:
            if multi:
                res = {k: v.view(B, -1).nanmean(1) for k, v in res.items()}
            res.update(_decomposition(out, batch.get("labels"), robot_label))
            return {k: v.detach().double().cpu() for k, v in res.items()}
        res["psnr_depth"] = psnr_masked(ri[:, 3:4].clamp(0, 1), xi[:, 3:4], valid)
        near = torch.as_tensor(batch["near"], dtype=torch.float64, device=x.device).reshape(-1)
        far = torch.as_tensor(batch["far"], dtype=torch.float64, device=x.device).reshape(-1)
        if multi:
            V = x.shape[1]
            near = near.repeat_interleave(V) if near.numel() == B else near
            far = far.repeat_interleave(V) if far.numel() == B else far
        pred_m = near.view(-1, 1, 1, 1) + ri[:, 3:4].double().clamp(0, 1) * (far - near).view(-1, 1, 1, 1)
        res.update(depth_error(pred_m, flat(batch["depth"]).double(), valid))
        if multi:
            res = {k: v.view(B, -1).nanmean(1) for k, v in res.items()}
        res.update(_decomposition(out, batch.get("labels"), robot_label))
    else:
        raise ValueError(f"unknown dataset kind {kind!r} (expected 'voxels' or 'rgbd')")
    return {k: v.detach().double().cpu() for k, v in res.items()}
