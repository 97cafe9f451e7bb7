"""Named presets of 3D-DLP-VC / 3D-DLP-V: ``presets(preset, dataset, variant) -> RunConfig``.

* ``paper`` — the paper's voxel hyperparameter table, the column of the dataset's family (declared by its
  registration, :mod:`dlp3d.core.data.families`; generic-shapes for a dataset none declares): 64³, K = 64,
  5 K-means iterations, N_keep 4000, n_samp 2048, base 32 channels, Adam 8e-5 / eps 1e-6, batch 32, with the
  prior table of its glimpse ratio; placement windows for scales up to 2 × the glimpse ratio; glimpse-CNN
  stem stride 2.
  Steps = epochs × ceil(0.8 · N / 32) with the paper's dataset sizes N (GenericShapes and
  ShapeNetScenes ≈ 40 000 scenes, MimicGen ≈ 180 000 frames, RGB-D-SD-v2 14 scenes × 5 augmentations).
  Meant for a GPU.
* ``cpu`` — a scaled-down model for 2 CPU cores (15–45 minutes of training): 32³ grids (glimpse 8³, patch
  8³), base 16 channels, K = 27 proposals (a cube, so the SSM ablations share K; 16 on robot frames) and
  M = 12 particles
  (GenericShapes has 3–7 objects plus the table), background CNN 16·(1, 1, 2, 4) (four levels take 32³ to
  2³), hidden width 128, glimpse-CNN stem stride 2 (as in ``paper``), batch 4, 3000 steps, Adam lr 3e-4 (the
  run is ~100× shorter than the paper's, so it needs larger steps), and a transparency warm-up of 300 steps
  (without one the background takes the scene before the particles learn). For 3D-DLP-V the z_t posterior's
  KL starts only at the end of the warm-up (``transparency_warmup_kl=False``), because with it on during the
  warm-up the transparency logits can all reach the floor and stay there. Kept from the paper on purpose:
  N_keep 4000 / n_samp 2048 (at 32³ they keep every occupied voxel; fewer drops dark objects before
  K-means), β, the prior table. Departures: β_rec = 1/D (the reconstruction sum divided by the grid side, as
  the authors' code does; with the paper's plain sum the KL terms are ignored) and ``max_scale`` 1.0 (tall
  objects span most of the normalised z range of a flat workspace). Robot frames (the ``mimicgen`` family)
  also get :data:`_ROBOT_CPU`, the fields that let the particles take the cubes and the arm instead of
  leaving the scene to the background, and 3D-DLP-VC / -V train 8000 steps there (:data:`_ROBOT_CPU_STEPS`).
  Every choice's measurement: docs/VOXEL_MODELS.md, docs/results/2026-12-20-mimicgen-particles.md and
  docs/results/2026-12-21-vc-budget.md.
* ``smoke`` — seconds: 16³, K = 8, M = 4, 4 base channels, 4 steps (tests and CI).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from dlp3d.core.config import ConfigError
from dlp3d.core.data.families import GENERIC_SHAPES, MIMICGEN, RGBD_SD_V2, SHAPENET_SCENES, dataset_family
from dlp3d.core.models.voxel.config import DLP3DVoxelConfig

__all__ = ["PaperRow", "paper_model_config", "presets"]


# paper, per dataset family (dlp3d.core.data.families, declared by each dataset's registration):
@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's 3D-DLP-VC / -V hyper-parameter table (appendix), per dataset family."""

    n_particles: int  # M
    beta_kl: float  # β_KL
    beta_f: float  # β_f, the appearance / background KL factor
    beta_obj: float  # β_obj, the active-particle regulariser
    glimpse_ratio: float  # glimpse side / grid side
    d_obj: int  # z_f size
    d_bg: int  # z_bg size
    fg_mults: tuple[int, ...]  # particle encoder / decoder width multipliers
    bg_mults: tuple[int, ...]  # background encoder / decoder width multipliers
    epochs: int  # training epochs at batch 32
    dataset_size: int  # scenes the epochs count over (80 % train split)


_PAPER_TABLE: dict[str, PaperRow] = {
    MIMICGEN: PaperRow(40, 0.02, 0.005, 0.02, 0.25, 4, 4, (2, 2, 4), (1, 1, 1, 2, 4), 16, 180_000),
    RGBD_SD_V2: PaperRow(24, 0.2, 0.005, 0.02, 0.125, 4, 4, (1, 2, 4), (1, 1, 1, 2, 4), 15, 70),
    GENERIC_SHAPES: PaperRow(16, 0.2, 0.005, 0.02, 0.25, 4, 4, (1, 2, 4), (1, 1, 1, 2, 4), 18, 40_000),
    SHAPENET_SCENES: PaperRow(24, 0.02, 0.005, 0.02, 0.25, 5, 5, (1, 2, 4), (1, 1, 1, 2, 8), 200, 40_000),
}
# prior table per glimpse ratio: (offset σ, scale σ)
_PRIOR_TABLE = {0.25: (0.2, 0.3), 0.125: (0.1, 0.15)}


# cpu preset, robot frames (the mimicgen family): what made the particles take the cubes and the arm instead
# of leaving the whole scene to the background (probes in docs/results/2026-12-20-mimicgen-particles.md)
_ROBOT_CPU: dict[str, Any] = {
    "selection_offset_weight": 0.0,  # keep proposals by covariance trace: the untrained offset term hid cubes
    "static_background": True,  # the background paints the static table only, not the moving arm or cubes
    "occupied_weight": 20.0,  # occupied voxels outweigh the empty ones inside each particle's window
    "posterior_init": "prior",  # start the offset / scale posteriors at the priors' width, not std 1
    "alpha_bias_init": 0.3,  # with a static background the particles must paint the arm: start less faint
    # K = 16 proposals, not 27: with 27 the K-means prior puts 2-3 clusters on one 4-5 cm cube, the trace rule
    # keeps them all, and two particles end up sharing the cube (3D-DLP-VC object recall 0.82, 96 % of cube
    # B's misses splits); with 16 about one cluster sits on each cube (3D-DLP-VC recall 0.931, 3D-DLP-V
    # 0.338 -> 0.79; docs/results/2026-12-21-proposals.md)
    "n_proposals": 16,
}


# cpu preset, robot frames: training steps per variant (3000 elsewhere). 3D-DLP-VC's particles keep taking
# over the cubes to about 8000 steps and gain nothing more by 15 000 (3 seeds, constant rate; a linear decay
# over the last 2000 steps did not help); 3D-DLP-V gains from the same budget in every seed (FG-ARI 0.146 ->
# 0.236, recall 0.225 -> 0.338 over 3 seeds; docs/results/2026-12-21-vc-budget.md). 8000 steps at batch 4
# fit the cpu preset's 45 minutes on one thread.
_ROBOT_CPU_STEPS: dict[str, int] = {"rgb": 8000, "occ": 8000}


def _robot_cpu(variant: str) -> dict[str, Any]:
    """The robot-frame fields for ``variant`` (the occupied-voxel weight and the alpha init are RGB-only)."""
    return {
        k: v
        for k, v in _ROBOT_CPU.items()
        if variant == "rgb" or k not in ("occupied_weight", "alpha_bias_init")
    }


def paper_model_config(dataset: str, variant: str) -> tuple[DLP3DVoxelConfig, int]:
    """The paper's model config for ``dataset`` and its number of training steps at batch 32."""
    row = _PAPER_TABLE[dataset_family(dataset)]
    gr = row.glimpse_ratio
    off_std, sc_std = _PRIOR_TABLE[gr]
    cfg = DLP3DVoxelConfig(
        variant=variant,
        n_proposals=64,
        n_particles=row.n_particles,
        kmeans_iters=5,
        kmeans_keep=4000,
        kmeans_samples=2048,
        glimpse_ratio=gr,
        max_scale=min(1.0, 2 * gr),
        glimpse_stem_stride=2,
        patch_size=16,
        base_channels=32,
        fg_mults=row.fg_mults,
        bg_mults=row.bg_mults,
        hidden_dim=256,
        d_obj=row.d_obj,
        d_bg=row.d_bg,
        beta_kl=row.beta_kl,
        beta_f=row.beta_f,
        beta_obj=row.beta_obj,
        offset_prior_std=off_std,
        scale_prior_std=sc_std,
    )
    steps = row.epochs * math.ceil(0.8 * row.dataset_size / 32)
    return cfg, steps


def presets(preset: str, dataset: str, variant: str):
    """RunConfig of ``preset`` for ``dataset`` (``variant`` 'rgb' for 3d-dlp-vc, 'occ' for 3d-dlp-v)."""
    from dlp3d.core.train.config import DataConfig, RunConfig, TrainConfig

    name = "3d-dlp-vc" if variant == "rgb" else "3d-dlp-v"
    if preset == "paper":
        model, steps = paper_model_config(dataset, variant)
        train = TrainConfig(
            steps=steps, batch_size=32, lr=8e-5, adam_eps=1e-6, eval_every=1000, ckpt_every=1000, log_every=50
        )
        data = DataConfig(dataset=dataset, resolution=64)
    elif preset == "cpu":
        fields: dict[str, Any] = dict(
            variant=variant,
            n_proposals=27,
            n_particles=12,
            kmeans_keep=4000,
            kmeans_samples=2048,
            glimpse_ratio=0.25,
            max_scale=1.0,
            beta_rec=1.0 / 32,
            glimpse_stem_stride=2,
            transparency_warmup=300,
            # 3D-DLP-V: the z_t KL starts at the hand-off (with it on during the warm-up, 2 of 3 seeds left
            # it with every particle off for good); 3D-DLP-VC keeps it on, its 3 measured seeds came out on
            transparency_warmup_kl=variant == "rgb",
            patch_size=8,
            base_channels=16,
            fg_mults=(1, 2, 4),
            bg_mults=(1, 1, 2, 4),
            hidden_dim=128,
        )
        robot = dataset_family(dataset) == MIMICGEN
        if robot:
            fields.update(_robot_cpu(variant))
        model = DLP3DVoxelConfig(**fields)
        train = TrainConfig(
            steps=_ROBOT_CPU_STEPS.get(variant, 3000) if robot else 3000,
            batch_size=4,
            lr=3e-4,
            adam_eps=1e-6,
            eval_every=500,
            val_batches=8,
            ckpt_every=500,
            log_every=25,
        )
        data = DataConfig(dataset=dataset, resolution=32)
    elif preset == "smoke":
        model = DLP3DVoxelConfig(
            variant=variant,
            n_proposals=8,
            n_particles=4,
            kmeans_keep=400,
            kmeans_samples=128,
            patch_size=4,
            base_channels=4,
            fg_mults=(1, 2),
            bg_mults=(1, 2),
            hidden_dim=32,
        )
        train = TrainConfig(
            steps=4, batch_size=2, lr=1e-3, eval_every=2, val_batches=1, ckpt_every=2, log_every=1
        )
        data = DataConfig(dataset=dataset, resolution=16)
    else:
        raise ConfigError(f"unknown preset {preset!r} for {name}; available: smoke, cpu, paper")
    return RunConfig(model=model, train=train, data=data, model_name=name, preset=preset)
