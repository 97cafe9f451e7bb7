"""Registers 2D-DLP (``2d-dlp``) and 3D-DLP-D (``3d-dlp-d``) in the model registry (RGB-D datasets)."""

from __future__ import annotations

from dlp3d.core.models.registry import register_model

from .config import DLP2DConfig, DLP3DDConfig
from .model import DLP2D, DLP3DD
from .presets import PRESETS_2D, PRESETS_3DD

__all__ = ["build_2d_dlp", "build_3d_dlp_d"]


def _check_info(name: str, cfg, info, channels: tuple[int, ...]) -> None:
    if info is None:
        return
    if info["kind"] != "rgbd":
        raise ValueError(f"{name}: needs an RGB-D dataset (kind 'rgbd'), got kind {info['kind']!r}")
    if info["channels"] not in channels:
        raise ValueError(
            f"{name}: needs {' or '.join(map(str, channels))}-channel input, the dataset has "
            f"{info['channels']}"
        )
    shape = tuple(info["spatial_shape"])
    if shape != (cfg.image_size, cfg.image_size):
        raise ValueError(
            f"{name}: model.image_size={cfg.image_size} but the dataset's images are {shape}; "
            f"set model.image_size={shape[-1]} (square images only)"
        )


def build_2d_dlp(cfg: DLP2DConfig, info=None) -> DLP2D:
    """2D-DLP on the RGB channels of an RGB-D dataset (``info``: a DatasetInfo or mapping, optional)."""
    _check_info("2d-dlp", cfg, info, (3, 4))
    return DLP2D(cfg)


def build_3d_dlp_d(cfg: DLP3DDConfig, info=None) -> DLP3DD:
    """3D-DLP-D on RGB + normalised depth."""
    _check_info("3d-dlp-d", cfg, info, (4,))
    return DLP3DD(cfg)


register_model(
    "2d-dlp",
    DLP2DConfig,
    build_2d_dlp,
    PRESETS_2D,
    kinds=("rgbd",),
    summary="2D DLP (DLPv3-style) on the RGB channels: SSM prior, STN glimpses, depth-ordered compositing",
)
register_model(
    "3d-dlp-d",
    DLP3DDConfig,
    build_3d_dlp_d,
    PRESETS_3DD,
    kinds=("rgbd",),
    summary="3D-DLP-D: particles from RGB-D images (split RGB/depth appearance latents)",
)
