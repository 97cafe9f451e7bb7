"""Registers the baselines in :mod:`dlp3d.core.models.registry` (``import dlp3d.baselines`` runs this)."""

from __future__ import annotations

from dlp3d.baselines.ae.configuration_ae import AEConfig
from dlp3d.baselines.ae.modeling_ae import build_ae
from dlp3d.baselines.presets import ae_presets, savi_presets, slate_presets, vae_presets
from dlp3d.baselines.savi.configuration_savi import SAViConfig
from dlp3d.baselines.savi.modeling_savi import build_savi
from dlp3d.baselines.slate.configuration_slate import SLATEConfig
from dlp3d.baselines.slate.modeling_slate import build_slate
from dlp3d.baselines.vae.configuration_vae import VAEConfig
from dlp3d.baselines.vae.modeling_vae import build_vae
from dlp3d.core.models.registry import register_model

register_model(
    "ae",
    AEConfig,
    build_ae,
    ae_presets,
    kinds=("voxels", "rgbd"),
    summary="deterministic conv autoencoder (RGB voxels, occupancy voxels or RGB-D; same loss as 3D-DLP)",
)
register_model(
    "vae",
    VAEConfig,
    build_vae,
    vae_presets,
    kinds=("voxels", "rgbd"),
    summary="variational conv autoencoder, tuned beta (RGB voxels, occupancy voxels or RGB-D)",
)
register_model(
    "savi",
    SAViConfig,
    build_savi,
    savi_presets,
    kinds=("rgbd",),
    summary="SAVi slot attention with learned slot init + predictor, RGB-D spatial broadcast decoder",
)
register_model(
    "slate",
    SLATEConfig,
    build_slate,
    slate_presets,
    kinds=("rgbd",),
    summary="SLATE: dVAE tokens + slot attention + autoregressive transformer decoder (RGB-D)",
)
