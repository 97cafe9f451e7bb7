"""Every baseline is registered and trains through the project's trainer (checkpoint, resume, load_trained,
reconstruct) on tiny in-memory datasets registered for this test."""

import json

import pytest
import torch
from torch.utils.data import Dataset

import dlp3d.baselines  # noqa: F401
from dlp3d.core.data.registry import DatasetSpec, register_dataset
from dlp3d.core.models.base import ReconOutput
from dlp3d.core.models.registry import get_model_entry, list_models
from dlp3d.core.presets import get_run_config
from dlp3d.core.train.trainer import load_trained, train


class _Voxels(Dataset):
    def __init__(self, channels: int, n: int, resolution: int = 16, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        self.occ = (torch.rand(n, 1, resolution, resolution, resolution, generator=g) < 0.1).float()
        self.rgb = torch.rand(n, 3, resolution, resolution, resolution, generator=g) * self.occ
        self.channels = channels

    def __len__(self):
        return len(self.occ)

    def __getitem__(self, i):
        x = self.rgb[i] if self.channels == 3 else self.occ[i]
        return {"x": x, "occ": self.occ[i], "labels": self.occ[i, 0].long() - 1, "index": i}


class _RGBD(Dataset):
    def __init__(self, n: int, size: int = 32, seed: int = 0):
        g = torch.Generator().manual_seed(seed)
        coarse = torch.rand(n, 4, 4, 4, generator=g)
        self.x = coarse.repeat_interleave(size // 4, -1).repeat_interleave(size // 4, -2)

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        return {"x": self.x[i], "valid": torch.ones(1, *self.x.shape[-2:], dtype=torch.bool), "index": i}


def _load_vox(channels):
    def load(root, split, resolution=16, **_):
        return _Voxels(channels, 6 if split == "train" else 2, resolution, seed=0 if split == "train" else 1)

    return load


register_dataset(DatasetSpec("test-bl-rgb", "voxels", 3, _load_vox(3), lambda r: True))
register_dataset(DatasetSpec("test-bl-occ", "voxels", 1, _load_vox(1), lambda r: True))
register_dataset(
    DatasetSpec(
        "test-bl-rgbd",
        "rgbd",
        4,
        lambda root, split, **_: _RGBD(6 if split == "train" else 2),
        lambda r: True,
    )
)


def test_registered_with_presets():
    names = set(list_models())
    assert {"ae", "vae", "savi", "slate"} <= names
    for name, kinds in [
        ("ae", {"voxels", "rgbd"}),
        ("vae", {"voxels", "rgbd"}),
        ("savi", {"rgbd"}),
        ("slate", {"rgbd"}),
    ]:
        assert set(get_model_entry(name).kinds) == kinds
    for preset in ("smoke", "cpu", "paper"):
        cfg = get_run_config("vae", "generic-shapes-rgb", preset)
        assert (
            cfg.model_name == "vae" and cfg.data.resolution == {"smoke": 16, "cpu": 32, "paper": 64}[preset]
        )
    # the baselines train on the same budget as the 3D-DLP model of their modality on the same dataset (the
    # robot frames' 8000 cpu steps, the paper's 72 000 MimicGen steps against 18 000 on GenericShapes)
    assert get_run_config("ae", "generic-shapes-rgb", "paper").train.steps == 18000
    assert get_run_config("ae", "mimicgen", "paper").train.steps == 72000
    assert get_run_config("vae", "mimicgen", "cpu").train.steps == 8000
    for preset in ("cpu", "paper"):
        for base, ours, dataset in [
            ("savi", "3d-dlp-d", "generic-shapes-rgbd"),
            ("slate", "3d-dlp-d", "mimicgen-rgbd"),
            ("ae", "3d-dlp-v", "generic-shapes-occ"),
            ("ae", "3d-dlp-vc", "mimicgen"),
            ("vae", "3d-dlp-v", "mimicgen-occ"),
        ]:
            b, o = get_run_config(base, dataset, preset).train, get_run_config(ours, dataset, preset).train
            assert (b.steps, b.batch_size) == (o.steps, o.batch_size)
    from dlp3d.baselines.presets import VAE_BETA  # the swept β (docs/BASELINES.md) reaches the presets

    for dataset, modality in [
        ("generic-shapes-rgb", "rgb_voxels"),
        ("generic-shapes-occ", "occ_voxels"),
        ("generic-shapes-rgbd", "rgbd"),
    ]:
        assert get_run_config("vae", dataset, "cpu").model.beta == VAE_BETA[modality]
    with pytest.raises(Exception, match="unknown preset"):
        get_run_config("ae", "generic-shapes-rgb", "huge")


@pytest.mark.parametrize(
    "model,dataset",
    [
        ("ae", "test-bl-rgb"),
        ("vae", "test-bl-occ"),
        ("vae", "test-bl-rgbd"),
        ("savi", "test-bl-rgbd"),
        ("slate", "test-bl-rgbd"),
    ],
)
@pytest.mark.slow
def test_train_checkpoint_resume_reconstruct(tmp_path, model, dataset):
    cfg = get_run_config(model, dataset, "smoke", ["train.threads=1", "train.device=cpu", "train.steps=4"])
    res = train(cfg, tmp_path, progress=False)
    assert res.step == 4 and res.checkpoint is not None and res.val_losses is not None
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert any(r["split"] == "train" and "rec" in r for r in rows)
    more = get_run_config(model, dataset, "smoke", ["train.threads=1", "train.device=cpu", "train.steps=6"])
    res2 = train(more, tmp_path, progress=False)
    assert res2.resumed_from is not None and res2.step == 6
    net, run_cfg = load_trained(tmp_path)
    assert run_cfg.model_name == model
    ds = get_dataset(dataset)
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    out = net.reconstruct(batch)
    assert isinstance(out, ReconOutput) and out.recon.shape == batch["x"].shape
    assert torch.isfinite(out.recon).all()
    if model in ("savi", "slate"):
        assert out.entity_masks.shape == (2, net.cfg.num_slots, *batch["x"].shape[-2:])


def get_dataset(name):
    from dlp3d.core.data.registry import load_dataset

    return load_dataset(name, "val", root="/nonexistent", resolution=16)


def test_sweep_scores_hand_computed():
    from dlp3d.baselines.sweep import score_reconstructions

    class Fixed(torch.nn.Module):
        def __init__(self, recon):
            super().__init__()
            self.recon = recon

        def reconstruct(self, batch):
            return ReconOutput(recon=self.recon)

    occ = torch.zeros(1, 1, 2, 2, 2)
    occ[0, 0, 0, 0, :] = 1.0  # two occupied voxels
    x = torch.zeros(1, 3, 2, 2, 2)
    recon = torch.zeros(1, 3, 2, 2, 2)
    recon[0, :, 0, 0, 0] = 0.1  # error 0.01 on 3 of the 6 occupied entries → MSE 0.005; norm 0.17 > 0.1
    recon[0, :, 1, 1, 1] = 0.5  # an error on an empty voxel: not in the masked PSNR, a false positive for IoU
    s = score_reconstructions(Fixed(recon), [{"x": x, "occ": occ}])
    assert s["masked_psnr"] == pytest.approx(-10 * torch.log10(torch.tensor(0.005)).item(), rel=1e-5)
    assert s["iou"] == pytest.approx(1 / 3)  # predicted {v000, v111} vs ground truth {v000, v001}


def test_dlp2d_is_core_model_reexported():
    from dlp3d.baselines import dlp2d
    from dlp3d.core.models.image.model import DLP2D

    assert dlp2d.DLP2D is DLP2D
    entry = get_model_entry(dlp2d.REGISTRY_NAME)
    assert entry.build is dlp2d.build_2d_dlp and entry.config_cls is dlp2d.DLP2DConfig
