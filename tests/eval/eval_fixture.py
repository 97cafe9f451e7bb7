"""Test fixture for the evaluation suite: a tiny real particle-style model and tiny real datasets.

Importing this module registers (all tagged ``test``, so ``--dataset all`` ignores them):
- dataset ``test-eval-blobs`` (RGB voxels 6³, train/val/test = 8/4/3): generatable — ``generate(root)`` writes
  ``<root>/test-eval-blobs/READY``; until then it is "missing";
- dataset ``test-eval-occ`` (occupancy voxels), always available;
- dataset ``test-eval-external``: needs external files (``generate=None``) — always skipped with instructions;
- model ``test-eval-blobnet``: conv encoder → E soft masks (softmax) + colours; ``reconstruct`` returns
  ``ReconOutput`` with recon, entity_masks, bg_mask, keypoints (mask centroids) and scales.
Used in-process and in submitit/subprocess jobs (``--plugin eval_fixture`` with this folder on PYTHONPATH).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from dlp3d.core.config import Config, doc
from dlp3d.core.data.registry import DatasetSpec, register_dataset
from dlp3d.core.models.base import ReconOutput
from dlp3d.core.models.registry import register_model
from dlp3d.core.train.config import DataConfig, DatasetInfo, RunConfig, TrainConfig

SPLITS = {"train": 8, "val": 4, "test": 3}
R = 6


class Blobs(torch.utils.data.Dataset):
    def __init__(self, split: str, channels: int = 3, resolution: int = R):
        if split not in SPLITS:
            raise KeyError(f"no split {split!r}")
        self.split, self.c, self.r = split, channels, resolution

    def __len__(self):
        return SPLITS[self.split]

    def __getitem__(self, i):
        g = torch.Generator().manual_seed(100 * list(SPLITS).index(self.split) + i)
        r = self.r
        occ = torch.zeros(1, r, r, r)
        labels = torch.full((r, r, r), -1, dtype=torch.long)
        labels[0] = 0
        occ[0, 0] = 1  # table
        rgb = torch.zeros(3, r, r, r)
        rgb[:, 0] = 0.5
        for k in (1, 2):
            lo = torch.randint(1, r - 2, (3,), generator=g)
            sl = (slice(lo[0], lo[0] + 2), slice(lo[1], lo[1] + 2), slice(lo[2], lo[2] + 2))
            occ[(0, *sl)] = 1
            labels[sl] = k
            rgb[(slice(None), *sl)] = torch.rand(3, 1, 1, 1, generator=g) * 0.8 + 0.2
        x = rgb * occ if self.c == 3 else occ.clone()
        return {"x": x, "occ": occ, "labels": labels, "index": i}


def _ready(root: Path) -> Path:
    return Path(root) / "test-eval-blobs" / "READY"


def _generate(root, **options):
    p = _ready(root)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("ok\n")


register_dataset(
    DatasetSpec(
        name="test-eval-blobs",
        kind="voxels",
        channels=3,
        load=lambda root, split, **o: Blobs(split, 3, **o),
        is_available=lambda root: _ready(root).exists(),
        generate=_generate,
        instructions="",
        summary="eval test fixture (generatable)",
        tags=("test",),
    )
)
register_dataset(
    DatasetSpec(
        name="test-eval-occ",
        kind="voxels",
        channels=1,
        load=lambda root, split, **o: Blobs(split, 1, **o),
        is_available=lambda root: True,
        summary="eval test fixture (occupancy)",
        tags=("test",),
    )
)
register_dataset(
    DatasetSpec(
        name="test-eval-external",
        kind="voxels",
        channels=3,
        load=lambda root, split, **o: None,
        is_available=lambda root: False,
        generate=None,
        instructions="download the fixture archive and unpack it into <data root>/test-eval-external/",
        tags=("test",),
    )
)


@dataclass
class BlobNetConfig(Config):
    entities: int = doc(3, "number of entities E (soft masks)")
    hidden: int = doc(8, "hidden channels")
    step_delay: float = doc(0.0, "seconds slept per training forward (lets a test interrupt mid-training)")


class BlobNet(nn.Module):
    def __init__(self, cfg: BlobNetConfig, info: DatasetInfo):
        super().__init__()
        self.cfg, c = cfg, info.channels
        self.enc = nn.Sequential(nn.Conv3d(c, cfg.hidden, 3, padding=1), nn.GELU())
        self.mask_head = nn.Conv3d(cfg.hidden, cfg.entities + 1, 1)  # E entities + background
        self.col_head = nn.Conv3d(cfg.hidden, c * (cfg.entities + 1), 1)

    def forward(self, batch):
        if self.training and self.cfg.step_delay:
            time.sleep(self.cfg.step_delay)
        x = batch["x"]
        h = self.enc(x)
        m = self.mask_head(h).softmax(1)  # [B, E+1, D, H, W]
        B, C = x.shape[:2]
        col = torch.sigmoid(self.col_head(h)).view(B, -1, C, *x.shape[2:])
        recon = (m.unsqueeze(2) * col).sum(1)
        return {"recon": recon, "masks": m}

    def loss(self, batch, out):
        rec = ((out["recon"] - batch["x"]) ** 2).mean()
        return {"loss": rec, "rec": rec}

    @torch.no_grad()
    def reconstruct(self, batch) -> ReconOutput:
        out = self.forward(batch)
        m = out["masks"]
        ent, bg = m[:, :-1], m[:, -1:]
        D, H, W = m.shape[2:]
        z, y, x = torch.meshgrid(
            *[(2 * torch.arange(n, device=m.device) + 1) / n - 1 for n in (D, H, W)], indexing="ij"
        )
        grid = torch.stack([x, y, z], -1)  # [D, H, W, 3]
        w = ent.flatten(2)
        w = w / w.sum(-1, keepdim=True).clamp_min(1e-8)
        kp = torch.einsum("ben,nc->bec", w, grid.view(-1, 3))
        var = torch.einsum("ben,benc->bec", w, (grid.view(1, 1, -1, 3) - kp[:, :, None]) ** 2)
        return ReconOutput(
            recon=out["recon"].clamp(0, 1),
            entity_masks=ent,
            bg_mask=bg,
            keypoints=kp,
            scales=2 * var.sqrt(),
            presence=ent.flatten(2).amax(-1),
        )


def _presets(preset: str, dataset: str) -> RunConfig:
    steps = {"smoke": 4, "cpu": 400, "paper": 4000}[preset]
    return RunConfig(
        model=BlobNetConfig(),
        train=TrainConfig(
            steps=steps,
            batch_size=4,
            lr=3e-2,
            eval_every=0,
            ckpt_every=2,
            log_every=1,
            keep_last=2,
            device="cpu",
        ),
        data=DataConfig(dataset=dataset),
        model_name="test-eval-blobnet",
    )


register_model(
    "test-eval-blobnet",
    BlobNetConfig,
    lambda cfg, info: BlobNet(cfg, info),
    _presets,
    kinds=("voxels",),
    summary="eval test fixture",
)
