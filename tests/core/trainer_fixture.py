"""Test fixture for the trainer: a tiny real model following the model protocol and a tiny real dataset.

Importing this module registers model ``test-tiny-ae`` and dataset ``test-blobs`` (voxels, RGB). Used by
tests/core/test_train.py, test_checkpoint.py, test_ddp.py and tests/reliability/test_faults.py, in-process and
in subprocesses (``python -c "import trainer_fixture; ..."`` with this folder on PYTHONPATH).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from dlp3d.core.config import Config, doc
from dlp3d.core.data.registry import DatasetSpec, register_dataset
from dlp3d.core.models.registry import register_model
from dlp3d.core.train.config import DataConfig, DatasetInfo, RunConfig, TrainConfig

HERE = Path(__file__).resolve().parent
SPLIT_SIZES = {"train": 16, "val": 6}


class BlobDataset(torch.utils.data.Dataset):
    """RGB voxel grids ``x [3, R, R, R]`` with one coloured cube; deterministic per (split, index)."""

    def __init__(self, split: str, resolution: int = 4, nan_index: int = -1):
        if split not in SPLIT_SIZES:
            raise KeyError(f"test-blobs has no split {split!r}")
        self.split, self.r, self.nan_index = split, resolution, nan_index
        self.n = SPLIT_SIZES[split]

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        g = torch.Generator().manual_seed(1000 * list(SPLIT_SIZES).index(self.split) + i)
        r = self.r
        occ = torch.zeros(1, r, r, r)
        lo = torch.randint(0, r - 1, (3,), generator=g)
        occ[:, lo[0] : lo[0] + 2, lo[1] : lo[1] + 2, lo[2] : lo[2] + 2] = 1.0
        colour = torch.rand(3, 1, 1, 1, generator=g)
        x = occ * colour
        if i == self.nan_index:
            x = x.clone()
            x[0, 0, 0, 0] = float("nan")
        labels = occ[0].long() - (occ[0] == 0).long()
        return {"x": x, "occ": occ, "labels": labels, "index": i}


register_dataset(
    DatasetSpec(
        name="test-blobs",
        kind="voxels",
        channels=3,
        load=lambda root, split, **opts: BlobDataset(split, **opts),
        is_available=lambda root: True,
        summary="trainer test fixture",
    )
)


@dataclass
class TinyConfig(Config):
    hidden: int = doc(8, "channels of the hidden layer")
    noise: float = doc(0.1, "std of the latent noise in training (exercises the RNG state)")
    step_delay: float = doc(0.0, "seconds slept per training forward so a test's kill lands mid-run")


class TinyAE(nn.Module):
    """Conv encoder -> noisy latent -> conv decoder. forward(batch) -> {"recon", "z"}."""

    def __init__(self, cfg: TinyConfig, info: DatasetInfo):
        super().__init__()
        c = info.channels
        self.cfg = cfg
        self.enc = nn.Conv3d(c, cfg.hidden, 3, padding=1)
        self.dec = nn.Conv3d(cfg.hidden, c, 3, padding=1)

    def forward(self, batch: dict) -> dict:
        if self.training and self.cfg.step_delay:
            time.sleep(self.cfg.step_delay)
        z = torch.tanh(self.enc(batch["x"]))
        if self.training and self.cfg.noise:
            z = z + self.cfg.noise * torch.randn_like(z)
        return {"recon": torch.sigmoid(self.dec(z)), "z": z}

    def loss(self, batch: dict, out: dict) -> dict:
        rec = ((out["recon"].float() - batch["x"].float()) ** 2).mean()
        reg = 1e-3 * (out["z"].float() ** 2).mean()
        return {"loss": rec + reg, "rec": rec, "reg": reg}


def _presets(preset: str, dataset: str) -> RunConfig:
    steps = {"smoke": 6, "cpu": 40, "paper": 1000}[preset]
    return RunConfig(
        model=TinyConfig(),
        train=TrainConfig(
            steps=steps,
            batch_size=4,
            lr=1e-2,
            eval_every=3,
            ckpt_every=3,
            log_every=1,
            keep_last=0,
            device="cpu",
        ),
        data=DataConfig(dataset=dataset),
        model_name="test-tiny-ae",
    )


register_model(
    "test-tiny-ae",
    TinyConfig,
    lambda cfg, info: TinyAE(cfg, info),
    _presets,
    kinds=("voxels",),
    summary="trainer test fixture",
)


def run_config(**train_overrides) -> RunConfig:
    cfg = _presets("smoke", "test-blobs")
    model_kw = {k[6:]: train_overrides.pop(k) for k in list(train_overrides) if k.startswith("model_")}
    data_kw = {k[5:]: train_overrides.pop(k) for k in list(train_overrides) if k.startswith("data_")}
    from dataclasses import replace

    return replace(
        cfg,
        train=replace(cfg.train, **train_overrides),
        model=replace(cfg.model, **model_kw),
        data=replace(cfg.data, **data_kw),
    )


def state_of(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}
