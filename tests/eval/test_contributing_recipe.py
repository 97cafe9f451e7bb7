"""docs/CONTRIBUTING.md, followed: "Add a reconstruction model" and "Add a dataset" as a user would do them.

The test writes a package of its own (``recipe_pkg``) holding exactly the files the recipes name — a
``configuration_<model>.py``, a ``modeling_<model>.py`` with ``build``, a ``register.py`` calling
``register_model`` with a presets function, and a dataset module calling ``register_dataset`` — and declares
both modules as entry points, as ``pip install -e`` of a package declaring them under
``[project.entry-points."dlp3d.models"]`` and ``[project.entry-points."dlp3d.datasets"]`` would (a
``.dist-info`` folder with ``entry_points.txt`` on the path; pip writes the same file). A fresh interpreter
must then list both in ``dlp3d-eval train --help``, train the model from its smoke preset with
``dlp3d-eval train``, and pass the model contract test (``tests/core/test_model_contract.py``) with no edit
to the suite — the recipes' promise.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

CONFIGURATION = '''
from dataclasses import dataclass

from dlp3d.core.config import Config, doc


@dataclass
class RecipeAEConfig(Config):
    """A one-layer voxel autoencoder (the recipe's example model)."""

    hidden: int = doc(4, "hidden channels of the 3-D conv encoder")
'''

MODELING = """
import torch
from torch import nn

from dlp3d.core.models.base import ReconOutput


class RecipeAE(nn.Module):
    def __init__(self, cfg, info):
        super().__init__()
        c = info.channels
        h = cfg.hidden
        self.net = nn.Sequential(nn.Conv3d(c, h, 3, padding=1), nn.GELU(), nn.Conv3d(h, c, 1))

    def forward(self, batch):
        return {"recon": torch.sigmoid(self.net(batch["x"]))}

    def loss(self, batch, out):
        rec = ((out["recon"] - batch["x"]) ** 2).sum() / batch["x"].shape[0]
        return {"loss": rec, "rec": rec}

    @torch.no_grad()
    def reconstruct(self, batch):
        return ReconOutput(recon=self.forward(batch)["recon"])


def build(cfg, info):
    return RecipeAE(cfg, info)
"""

REGISTER = """
from dlp3d.core.models.registry import register_model
from dlp3d.core.train.config import DataConfig, RunConfig, TrainConfig

from .configuration_recipe_ae import RecipeAEConfig
from .modeling_recipe_ae import build


def presets(preset, dataset):
    steps = {"smoke": 3, "cpu": 300, "paper": 3000}[preset]  # a few steps: the recipe's smoke check
    return RunConfig(
        model=RecipeAEConfig(),
        train=TrainConfig(steps=steps, batch_size=2, lr=1e-3, eval_every=0, ckpt_every=0, log_every=1),
        data=DataConfig(dataset=dataset),
        model_name="recipe-ae",
        preset=preset,
    )


register_model("recipe-ae", RecipeAEConfig, build, presets, kinds=("voxels",), summary="the recipe's model")
"""

DATASET = '''
import torch

from dlp3d.core.data.registry import DatasetSpec, register_dataset


class Cubes(torch.utils.data.Dataset):
    """Tiny RGB voxel scenes (8³): one coloured 3³ cube each, labelled 0."""

    def __init__(self, split):
        self.n = {"train": 6, "val": 2, "test": 2}[split]
        self.offset = {"train": 0, "val": 100, "test": 200}[split]

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        g = torch.Generator().manual_seed(self.offset + i)
        occ = torch.zeros(1, 8, 8, 8)
        labels = torch.full((8, 8, 8), -1, dtype=torch.long)
        lo = torch.randint(0, 5, (3,), generator=g).tolist()
        sl = (slice(lo[0], lo[0] + 3), slice(lo[1], lo[1] + 3), slice(lo[2], lo[2] + 3))
        occ[(0, *sl)] = 1
        labels[sl] = 0
        x = occ * torch.rand(3, 1, 1, 1, generator=g)
        return {"x": x, "occ": occ, "labels": labels, "index": i}


register_dataset(
    DatasetSpec(
        name="recipe-cubes",
        kind="voxels",
        channels=3,
        load=lambda root, split, **options: Cubes(split),
        is_available=lambda root: True,
        summary="the recipe's dataset",
    )
)
'''

ENTRY_POINTS = """
[dlp3d.models]
recipe-ae = recipe_pkg.register

[dlp3d.datasets]
recipe-cubes = recipe_pkg.datasets
"""


def _write_package(site: Path) -> None:
    pkg = site / "recipe_pkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "configuration_recipe_ae.py").write_text(CONFIGURATION)
    (pkg / "modeling_recipe_ae.py").write_text(MODELING)
    (pkg / "register.py").write_text(REGISTER)
    (pkg / "datasets.py").write_text(DATASET)
    dist = site / "recipe_pkg-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: recipe-pkg\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(textwrap.dedent(ENTRY_POINTS))


def _run(args: list[str], site: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), *sys.path]), OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow
def test_add_a_model_and_a_dataset_by_the_recipes(tmp_path):
    site = tmp_path / "site"
    _write_package(site)
    cli = ["-m", "dlp3d.eval.cli", "train"]

    listing = _run([*cli, "--model", "x", "--dataset", "y", "--help"], site, tmp_path)
    assert listing.returncode == 0, listing.stderr
    assert "recipe-ae" in listing.stdout and "recipe-cubes" in listing.stdout

    out = tmp_path / "run"
    args = ["--model", "recipe-ae", "--dataset", "recipe-cubes", "--preset", "smoke", "--out", str(out)]
    run = _run([*cli, *args, "--no-progress"], site, tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    cfg = json.loads((out / "run_config.json").read_text())
    assert cfg["model_name"] == "recipe-ae" and cfg["model"] == {"hidden": 4}
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert max(steps) == 3
    assert any(p.name.startswith("step_") for p in (out / "checkpoints").iterdir())

    contract = _run(
        [
            "-m",
            "pytest",
            "-v",
            "-n",
            "0",
            "-p",
            "no:cacheprovider",
            "-o",
            "addopts=",
            "-k",
            "recipe-ae",
            str(ROOT / "tests" / "core" / "test_model_contract.py"),
        ],
        site,
        ROOT,
    )
    assert contract.returncode == 0, contract.stdout[-3000:] + contract.stderr[-2000:]
    ran = [line for line in contract.stdout.splitlines() if "recipe-ae" in line and "PASSED" in line]
    assert ran, contract.stdout[-3000:]
