"""Registers 3D-DLP-VC (``3d-dlp-vc``, RGB voxels) and 3D-DLP-V (``3d-dlp-v``, occupancy voxels)."""

from __future__ import annotations

from typing import Any

from dlp3d.core.models.registry import register_model
from dlp3d.core.models.voxel.config import DLP3DVoxelConfig
from dlp3d.core.models.voxel.model import DLP3DVoxel
from dlp3d.core.models.voxel.presets import presets


def _build(variant: str):
    def build(cfg: DLP3DVoxelConfig, info: Any) -> DLP3DVoxel:
        kind = info["kind"]
        if kind != "voxels":
            raise ValueError(f"3D-DLP voxel models need a voxel dataset (kind 'voxels'), got kind {kind!r}")
        if cfg.variant != variant:
            raise ValueError(
                f"model config variant {cfg.variant!r} does not match the model ({variant!r}); set "
                f"model.variant={variant}"
            )
        if info["channels"] != cfg.in_channels:
            raise ValueError(
                f"dataset {info['name']!r} has {info['channels']} input channels but the {variant} voxel "
                "model "
                f"expects {cfg.in_channels} ({'RGB' if variant == 'rgb' else 'occupancy'} voxels)"
            )
        return DLP3DVoxel(cfg, tuple(info["spatial_shape"]))

    return build


register_model(
    "3d-dlp-vc",
    DLP3DVoxelConfig,
    _build("rgb"),
    lambda preset, dataset: presets(preset, dataset, "rgb"),
    kinds=("voxels",),
    summary="3D-DLP-VC: latent particles of RGB voxel grids (appearance-aware K-means prior)",
)
register_model(
    "3d-dlp-v",
    DLP3DVoxelConfig,
    _build("occ"),
    lambda preset, dataset: presets(preset, dataset, "occ"),
    kinds=("voxels",),
    summary="3D-DLP-V: latent particles of occupancy voxel grids (geometry-only K-means prior)",
)
