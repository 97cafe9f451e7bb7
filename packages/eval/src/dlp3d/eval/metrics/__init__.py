"""Reconstruction metrics (per sample; definitions in each function's docstring and docs/EVALUATION.md)."""

from .ari import foreground_ari
from .compute import HIGHER_IS_BETTER, compute_metrics, metric_names, region_psnr
from .image import SSIM_CONVENTION, depth_error, psnr, ssim
from .perceptual import LPIPSAlex, LPIPSWeightsMissing, lpips
from .voxel import iou, masked_psnr, predicted_occupancy

__all__ = [
    "masked_psnr",
    "iou",
    "predicted_occupancy",
    "psnr",
    "ssim",
    "SSIM_CONVENTION",
    "depth_error",
    "lpips",
    "LPIPSAlex",
    "LPIPSWeightsMissing",
    "foreground_ari",
    "compute_metrics",
    "metric_names",
    "region_psnr",
    "HIGHER_IS_BETTER",
]
