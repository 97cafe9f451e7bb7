"""Smoke training of 3D-DLP-D and 2D-DLP through the trainer on a freshly generated
generic-shapes-rgbd (10 scenes, 32×32)."""

import pytest
import torch

from dlp3d.core.data.registry import get_dataset_spec, load_dataset
from dlp3d.core.models.base import ReconOutput
from dlp3d.core.presets import get_run_config
from dlp3d.core.train import load_trained, train


@pytest.fixture(scope="module")
def rgbd_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    get_dataset_spec("generic-shapes-rgbd").generate(root, count=10, image_size=32, progress=False)
    return root


@pytest.mark.slow
@pytest.mark.parametrize("model_name", ["3d-dlp-d", "2d-dlp"])
def test_smoke_training_run_through_the_trainer(rgbd_root, tmp_path, model_name):
    overrides = [f"data.root={rgbd_root}", "train.steps=3", "train.seed=1"]
    cfg = get_run_config(model_name, "generic-shapes-rgbd", "smoke", overrides)
    result = train(cfg, tmp_path / "run", progress=False)
    assert result.step == 3 and result.checkpoint is not None
    for key in ("loss", "rec_rgb", "kl_kp", "kl_depth", "obj"):
        assert key in result.train_losses
    assert ("rec_depth" in result.train_losses) == (model_name == "3d-dlp-d")
    model, cfg2 = load_trained(result.checkpoint)
    assert cfg2.model == cfg.model and not model.training
    ds = load_dataset("generic-shapes-rgbd", "test", root=rgbd_root)
    batch = {k: v[None] if torch.is_tensor(v) else v for k, v in ds[0].items()}
    out = model.reconstruct(batch)
    assert isinstance(out, ReconOutput)
    c = 4 if model_name == "3d-dlp-d" else 3
    assert out.recon.shape == (1, c, 32, 32) and torch.isfinite(out.recon).all()
    assert out.entity_masks.shape == (1, cfg.model.n_particles, 32, 32)
