"""Named presets (smoke / cpu / paper) of the baselines, per dataset.

Choices (see docs/BASELINES.md for the measured costs):

* ``smoke`` — seconds: 16³ grids, 8-channel networks, 4 steps (tests, CI).
* ``cpu``   — 15–30 min on 2 CPU cores: 32³ grids (the 3D-DLP cpu preset's resolution), the dataset's native
  RGB-D size, networks about a quarter of the paper width.
* ``paper`` — 64³ grids / 64×64 images, widths comparable to the 3D-DLP paper models (base CNN channels 32),
  a GPU budget matching the paper's epochs (GenericShapes: 18 epochs; MimicGen RGB-D: 20).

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


def _train(
    preset: str, *, cpu_steps: int, paper_steps: int, batch: dict[str, int], lr: dict[str, float]
) -> TrainConfig:
    if preset == "smoke":
        return TrainConfig(
            steps=4,
            batch_size=batch["smoke"],
            lr=lr["smoke"],
            eval_every=2,
            val_batches=1,
            ckpt_every=2,
            log_every=1,
            keep_last=2,
        )
    if preset == "cpu":
        return TrainConfig(
            steps=cpu_steps,
            batch_size=batch["cpu"],
            lr=lr["cpu"],
            eval_every=250,
            val_batches=8,
            ckpt_every=250,
            log_every=10,
            keep_last=2,
        )
    return TrainConfig(
        steps=paper_steps,
        batch_size=batch["paper"],
        lr=lr["paper"],
        eval_every=2000,
        val_batches=50,
        ckpt_every=2000,
        log_every=50,
        keep_last=3,
        bf16=True,
        grad_clip=0.0,
    )


def _data(preset: str, dataset: str, voxels: bool) -> DataConfig:
    return DataConfig(dataset=dataset, resolution=VOXEL_RESOLUTION[preset] if voxels else None)


def _is_voxel_dataset(dataset: str) -> bool:
    from dlp3d.core.data.registry import get_dataset_spec

    try:
        return get_dataset_spec(dataset).kind == "voxels"
    except KeyError:
        return not ("rgbd" in dataset or dataset.startswith("2d-"))


_AE_NETS = {
    "smoke": dict(base_channels=8, ch_mult=(1, 2), blocks=1, latent_channels=4),
    "cpu": dict(base_channels=16, ch_mult=(1, 2, 4), blocks=1, latent_channels=8),
    "paper": dict(base_channels=32, ch_mult=(1, 2, 4, 4), blocks=1, latent_channels=8),
}
_AE_BATCH = {"smoke": 2, "cpu": 8, "paper": 16}
_AE_LR = {"smoke": 1e-3, "cpu": 5e-4, "paper": 8e-5}


def ae_presets(preset: str, dataset: str) -> RunConfig:
    _check(preset)
    vox = _is_voxel_dataset(dataset)
    return RunConfig(
        model=AEConfig(**_AE_NETS[preset]),
        train=_train(preset, cpu_steps=1500, paper_steps=40000, batch=_AE_BATCH, lr=_AE_LR),
        data=_data(preset, dataset, vox),
        model_name="ae",
        preset=preset,
    )


# β chosen by the sweep in docs/BASELINES.md (per modality: the KL scale differs with the number of voxels).
VAE_BETA = {"rgb_voxels": 1e-3, "occ_voxels": 1e-3, "rgbd": 1e-3}


def vae_presets(preset: str, dataset: str) -> RunConfig:
    _check(preset)
    vox = _is_voxel_dataset(dataset)
    from dlp3d.baselines.common.modality import modality_from_info
    from dlp3d.core.data.registry import get_dataset_spec

    try:
        beta = VAE_BETA[modality_from_info(get_dataset_spec(dataset))]
    except (KeyError, ValueError):
        beta = VAEConfig.beta
    return RunConfig(
        model=VAEConfig(**_AE_NETS[preset], beta=beta),
        train=_train(preset, cpu_steps=1500, paper_steps=40000, batch=_AE_BATCH, lr=_AE_LR),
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
        train=_train(
            preset,
            cpu_steps=1500,
            paper_steps=90000,
            batch={"smoke": 2, "cpu": 8, "paper": 32},
            lr={"smoke": 1e-3, "cpu": 4e-4, "paper": 2e-4},
        ),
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
        tau_steps=1000,
    ),
    "paper": dict(),
}


def slate_presets(preset: str, dataset: str) -> RunConfig:
    _check(preset)
    return RunConfig(
        model=SLATEConfig(**_SLATE_NETS[preset]),
        train=_train(
            preset,
            cpu_steps=1500,
            paper_steps=90000,
            batch={"smoke": 2, "cpu": 8, "paper": 32},
            lr={"smoke": 1e-3, "cpu": 3e-4, "paper": 1e-4},
        ),
        data=_data(preset, dataset, False),
        model_name="slate",
        preset=preset,
    )
