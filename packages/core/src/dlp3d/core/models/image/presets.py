"""Named presets of the image particle models: ``smoke`` (seconds), ``cpu`` (15–30 min here), ``paper``.

``paper`` follows the paper's 3D-DLP-D hyperparameter table (appendix), the column of the dataset's family
(declared by its registration, :mod:`dlp3d.core.data.families`):

| column (families)                                   | M  | K (patch)  | β_KL | β_obj | glimpse | FG mult   |
|-----------------------------------------------------|----|------------|------|-------|---------|-----------|
| GenericShapes (generic-shapes, shapenet-scenes)     | 30 | 64 (8)     | 0.08 | 0.08  | 0.25    | (1, 4, 8) |
| MimicGen (mimicgen)                                 | 16 | 64 (8)     | 0.02 | 0.01  | 0.25    | (1, 2, 4) |
| RGB-D Scenes v2 (rgbd-sd-v2)                        | 64 | 256 (4)    | 0.02 | 0.02  | 0.125   | (2, 4, 8) |

The table has no ShapeNetScenes column, so that family reads GenericShapes'; a dataset no registration
declares a family for (an imported one) gets GenericShapes', the generic defaults.

all with 64×64 images, base CNN width 32, β_f 0.005, d_obj = d_bg = 4, BG mult (1, 1, 1, 2, 4), Adam 8e-5, and
the prior table's σ's for the glimpse ratio (0.2 / 0.3, or 0.1 / 0.15 at ratio 0.125). The paper states
epochs (18 / 20 / 15), not steps or batch size; ``paper`` uses batch 32 and 20 000 steps (≈ 18 epochs of a
35k-image training split); set ``train.steps`` for your dataset size. 2D-DLP uses the same table (it is the
architecture 3D-DLP-D extends) on the RGB channels.

``cpu`` (15–30 minutes on 2 CPU cores): the paper's structure with narrower networks — base width 16, FG
mult (1, 2, 4), BG mult (1, 1, 2, 2, 4), prior CNN 16, MLP 128, interaction width 64 — M = 12 particles (the
GenericShapes scenes hold 3–7 objects) of K = 64 proposals, batch 8, 2000 steps, lr 4e-4 (5× the paper's 8e-5
for a run of 10× fewer steps), fp32 and one intra-op thread (oneDNN threads stall when shared cores are
oversubscribed; ``train.threads=2`` on an idle machine), and a Gumbel-top-M selection temperature of 1
(``selection_temperature``; the paper's rule is the τ = 0 limit, which ``paper`` keeps): with τ = 0 at this
budget the particles lock onto the same patches in every scene. The paper's β's are kept. What each choice
changed is measured in docs/EVALUATION.md (3D-DLP-D).

``smoke``: 32×32 images, K = 16, M = 4, base width 4 — a forward/backward in well under a second; for tests
(its dataset must be generated at 32×32, or override ``model.image_size``).
"""

from __future__ import annotations

from dlp3d.core.config import ConfigError
from dlp3d.core.data.families import GENERIC_SHAPES, MIMICGEN, RGBD_SD_V2, SHAPENET_SCENES, dataset_family
from dlp3d.core.train.config import DataConfig, RunConfig, TrainConfig

from .config import DLP2DConfig, DLP3DDConfig, ImageDLPConfig

__all__ = ["image_presets", "paper_model_fields"]

#: The column of the image table each dataset family reads.
_COLUMN = {
    GENERIC_SHAPES: GENERIC_SHAPES,
    SHAPENET_SCENES: GENERIC_SHAPES,
    MIMICGEN: MIMICGEN,
    RGBD_SD_V2: RGBD_SD_V2,
}


def paper_model_fields(dataset: str) -> dict:
    """The paper's table values for the dataset's family (model fields only)."""
    common = dict(
        image_size=64,
        base_channels=32,
        d_obj=4,
        d_bg=4,
        beta_f=0.005,
        bg_mults=(1, 1, 1, 2, 4),
        mlp_hidden=256,
        interaction_dim=256,
        prior_channels=32,
    )
    column = _COLUMN[dataset_family(dataset)]
    if column == MIMICGEN:
        return {
            **common,
            "n_particles": 16,
            "patch_size": 8,
            "beta_kl": 0.02,
            "beta_obj": 0.01,
            "glimpse_ratio": 0.25,
            "fg_mults": (1, 2, 4),
        }
    if column == RGBD_SD_V2:
        return {
            **common,
            "n_particles": 64,
            "patch_size": 4,
            "beta_kl": 0.02,
            "beta_obj": 0.02,
            "glimpse_ratio": 0.125,
            "fg_mults": (2, 4, 8),
            "offset_prior_std": 0.1,
            "scale_prior_std": 0.15,
        }
    return {
        **common,
        "n_particles": 30,
        "patch_size": 8,
        "beta_kl": 0.08,
        "beta_obj": 0.08,
        "glimpse_ratio": 0.25,
        "fg_mults": (1, 4, 8),
    }


def _model_fields(preset: str, dataset: str) -> dict:
    paper = paper_model_fields(dataset)
    if preset == "paper":
        return paper
    betas = {k: paper[k] for k in ("beta_kl", "beta_obj", "beta_f")}
    if preset == "cpu":
        return {
            **betas,
            "image_size": 64,
            "patch_size": 8,
            "n_particles": 12,
            "glimpse_ratio": 0.25,
            "base_channels": 16,
            "fg_mults": (1, 2, 4),
            "bg_mults": (1, 1, 2, 2, 4),
            "prior_channels": 16,
            "mlp_hidden": 128,
            "interaction_dim": 64,
            "d_obj": 4,
            "d_bg": 4,
            "selection_temperature": 1.0,
        }
    if preset == "smoke":
        return {
            **betas,
            "image_size": 32,
            "patch_size": 8,
            "n_particles": 4,
            "glimpse_ratio": 0.25,
            "base_channels": 4,
            "fg_mults": (1, 2),
            "bg_mults": (1, 1),
            "prior_channels": 4,
            "mlp_hidden": 16,
            "interaction_dim": 16,
            "d_obj": 2,
            "d_bg": 2,
        }
    raise ConfigError(f"unknown preset {preset!r}; available: smoke, cpu, paper")


def _train(preset: str) -> TrainConfig:
    if preset == "paper":
        return TrainConfig(steps=20000, batch_size=32, lr=8e-5, eval_every=2000, ckpt_every=2000)
    if preset == "cpu":
        return TrainConfig(
            steps=2000,
            batch_size=8,
            lr=4e-4,
            eval_every=500,
            val_batches=4,
            ckpt_every=500,
            threads=1,
            log_every=10,
        )
    return TrainConfig(steps=3, batch_size=2, lr=1e-3, eval_every=0, ckpt_every=0, log_every=1)


def image_presets(model_cls: type[ImageDLPConfig], model_name: str):
    """``presets(preset, dataset) -> RunConfig`` for the registry entry of ``model_name``."""

    def presets(preset: str, dataset: str) -> RunConfig:
        cfg = model_cls(**_model_fields(preset, dataset))
        cfg.validate()
        data = DataConfig(dataset=dataset)
        return RunConfig(model=cfg, train=_train(preset), data=data, model_name=model_name, preset=preset)

    return presets


PRESETS_2D = image_presets(DLP2DConfig, "2d-dlp")
PRESETS_3DD = image_presets(DLP3DDConfig, "3d-dlp-d")
