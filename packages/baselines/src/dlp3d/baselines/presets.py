"""Named presets (smoke / cpu / paper) of the baselines, per dataset.

Choices (see docs/BASELINES.md for the measured costs):

* ``smoke`` — seconds: 16³ grids, 8-channel networks, 4 steps (tests, CI).
* ``cpu``   — 15–40 min on 2 CPU cores: 32³ grids (the 3D-DLP cpu preset's resolution), the dataset's native
  RGB-D size, networks about a quarter of the paper width.
* ``paper`` — 64³ grids / 64×64 images, widths comparable to the 3D-DLP paper models (base CNN channels 32).

Step counts and batch sizes are those of the 3D-DLP model of the same modality at the same preset on the same
dataset.

Optimiser settings match the 3D-DLP models (Adam, lr 8e-5 at ``paper``) for AE/VAE; SAVi and SLATE use the
learning rates of their papers (2e-4, 1e-4; the trainer has no per-module rates, so SLATE's dVAE shares the
transformer's).
"""

from __future__ import annotations

from dlp3d.baselines.ae.configuration_ae import AEConfig
from dlp3d.baselines.savi.configuration_savi import SAViConfig
from dlp3d.baselines.slate.configuration_slate import SLATEConfig
from dlp3d.baselines.vae.configuration_vae import VAEConfig
from dlp3d.core.config import ConfigError
from dlp3d.core.train.config import DataConfig, RunConfig, TrainConfig

__all__ = ["ae_presets", "vae_presets", "savi_presets", "slate_presets", "VOXEL_RESOLUTION"]

VOXEL_RESOLUTION = {"smoke": 16, "cpu": 32, "paper": 64}


def _check(preset: str) -> None:
    if preset not in VOXEL_RESOLUTION:
        raise ConfigError(f"unknown preset {preset!r}; available: {', '.join(VOXEL_RESOLUTION)}")


# Training budgets (steps, batch size): those of the 3D-DLP model of the same modality at the same preset ON
# THE SAME DATASET (3D-DLP-VC for RGB voxels, 3D-DLP-V for occupancy, 3D-DLP-D for RGB-D), so a baseline sees
# exactly as many training samples as ours (e.g. the robot frames' longer cpu budget, the paper's per-family
# epochs). A dataset no registry knows is budgeted like the GenericShapes dataset of its modality.
_REFERENCE_MODEL = {
    "voxels": ("3d-dlp-vc", "generic-shapes-rgb"),
    "occupancy": ("3d-dlp-v", "generic-shapes-occ"),
    "rgbd": ("3d-dlp-d", "generic-shapes-rgbd"),
}


def _budget(preset: str, kind: str, dataset: str) -> tuple[int, int]:
    from dlp3d.core.data.registry import get_dataset_spec
    from dlp3d.core.models.registry import get_model_entry

    try:
        spec = get_dataset_spec(dataset)
    except KeyError:
        spec = None
    if kind == "voxels" and spec is not None and spec.channels == 1:
        kind = "occupancy"
    name, fallback = _REFERENCE_MODEL[kind]
    train = get_model_entry(name).presets(preset, dataset if spec is not None else fallback).train
    return train.steps, train.batch_size


def _train(preset: str, kind: str, dataset: str, lr: dict[str, float]) -> TrainConfig:
    steps, batch = _budget(preset, kind, dataset)
    if preset == "smoke":
        return TrainConfig(
            steps=steps,
            batch_size=batch,
            lr=lr["smoke"],
            eval_every=2,
            val_batches=1,
            ckpt_every=2,
            log_every=1,
            keep_last=2,
        )
    if preset == "cpu":
        return TrainConfig(
            steps=steps,
            batch_size=batch,
            lr=lr["cpu"],
            eval_every=500,
            val_batches=8,
            ckpt_every=250,
            log_every=10,
            keep_last=2,
            bf16=True,
        )
    return TrainConfig(
        steps=steps,
        batch_size=batch,
        lr=lr["paper"],
        eval_every=2000,
        val_batches=50,
        ckpt_every=2000,
        log_every=50,
        keep_last=3,
    )


def _data(preset: str, dataset: str, voxels: bool) -> DataConfig:
    return DataConfig(dataset=dataset, resolution=VOXEL_RESOLUTION[preset] if voxels else None)


def _is_voxel_dataset(dataset: str) -> bool:
    from dlp3d.core.data.registry import get_dataset_spec

    try:
        return get_dataset_spec(dataset).kind == "voxels"
    except KeyError:
        return not ("rgbd" in dataset or dataset.startswith("2d-"))


# Widths chosen so the parameter counts match the 3D-DLP model of the same modality and preset
# (table in docs/BASELINES.md, `python -m dlp3d.baselines.param_counts`). 2D convs have 1/3 of the weights
# of 3D ones, so the RGB-D AE is twice as wide to stay comparable to 3D-DLP-D.
_AE_NETS = {
    "voxels": {
        "smoke": dict(base_channels=8, ch_mult=(1, 2), blocks=1, latent_channels=4),
        "cpu": dict(base_channels=16, ch_mult=(1, 2, 4), blocks=1, latent_channels=8),
        "paper": dict(base_channels=32, ch_mult=(1, 2, 4, 4), blocks=1, latent_channels=8),
    },
    "rgbd": {
        "smoke": dict(base_channels=8, ch_mult=(1, 2), blocks=1, latent_channels=4),
        "cpu": dict(base_channels=32, ch_mult=(1, 2, 4), blocks=1, latent_channels=8),
        "paper": dict(base_channels=64, ch_mult=(1, 2, 4, 4), blocks=1, latent_channels=8),
    },
}
_AE_LR = {"smoke": 1e-3, "cpu": 3e-4, "paper": 8e-5}


def ae_presets(preset: str, dataset: str) -> RunConfig:
    _check(preset)
    vox = _is_voxel_dataset(dataset)
    return RunConfig(
        model=AEConfig(**_AE_NETS["voxels" if vox else "rgbd"][preset]),
        train=_train(preset, "voxels" if vox else "rgbd", dataset, _AE_LR),
        data=_data(preset, dataset, vox),
        model_name="ae",
        preset=preset,
    )


# β picked per modality by the short sweep in docs/BASELINES.md (best validation masked PSNR / IoU / PSNR);
# the scale differs per modality because the reconstruction terms are sums over voxels or pixels.
VAE_BETA = {"rgb_voxels": 10.0, "occ_voxels": 0.1, "rgbd": 0.1}


def vae_presets(preset: str, dataset: str) -> RunConfig:
    _check(preset)
    vox = _is_voxel_dataset(dataset)
    from dlp3d.core.data.modality import modality_of
    from dlp3d.core.data.registry import get_dataset_spec

    try:
        beta = VAE_BETA[modality_of(get_dataset_spec(dataset))]
    except (KeyError, ValueError):
        beta = VAEConfig.beta
    return RunConfig(
        model=VAEConfig(**_AE_NETS["voxels" if vox else "rgbd"][preset], beta=beta),
        train=_train(preset, "voxels" if vox else "rgbd", dataset, _AE_LR),
        data=_data(preset, dataset, vox),
        model_name="vae",
        preset=preset,
    )


_SAVI_NETS = {
    "smoke": dict(num_slots=4, slot_dim=16, mlp_hidden=32, enc_channels=8, dec_channels=8, dec_upsamplings=2),
    "cpu": dict(
        num_slots=8, slot_dim=64, mlp_hidden=128, enc_channels=32, dec_channels=32, dec_upsamplings=3
    ),
    "paper": dict(),
}


def savi_presets(preset: str, dataset: str) -> RunConfig:
    _check(preset)
    return RunConfig(
        model=SAViConfig(**_SAVI_NETS[preset]),
        train=_train(preset, "rgbd", dataset, {"smoke": 1e-3, "cpu": 4e-4, "paper": 2e-4}),
        data=_data(preset, dataset, False),
        model_name="savi",
        preset=preset,
    )


_SLATE_NETS = {
    "smoke": dict(
        vocab_size=16,
        dvae_channels=8,
        d_model=16,
        num_slots=4,
        slot_dim=16,
        mlp_hidden=32,
        tf_layers=1,
        tf_heads=2,
        tau_steps=4,
    ),
    "cpu": dict(
        vocab_size=128,
        dvae_channels=32,
        d_model=64,
        num_slots=8,
        slot_dim=64,
        mlp_hidden=128,
        tf_layers=2,
        tf_heads=4,
        tau_steps=1000,  # anneal over half of the cpu budget (2000 steps, the 3D-DLP-D cpu preset)
    ),
    "paper": dict(tau_steps=10000),  # anneal over half of the 20000 steps
}


def slate_presets(preset: str, dataset: str) -> RunConfig:
    _check(preset)
    return RunConfig(
        model=SLATEConfig(**_SLATE_NETS[preset]),
        train=_train(preset, "rgbd", dataset, {"smoke": 1e-3, "cpu": 3e-4, "paper": 1e-4}),
        data=_data(preset, dataset, False),
        model_name="slate",
        preset=preset,
    )
