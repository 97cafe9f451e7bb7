"""2D models see their own image size: the training dataset, the token datasets and the live rollout all
prepare camera images with the same function (dlp3d.policy.frames.images)."""

import os

import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_EGL_DEVICE_ID", "0")  # see test_rollout.py

from dlp3d.policy.frames.images import resize_nearest, rgb_to_model_input, scale_intrinsics  # noqa: E402


def test_rgb_to_model_input_values():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (2, 5, 16, 16, 3), dtype=np.uint8)
    same = rgb_to_model_input(img, 16)  # capture already at the model size: only /255 and channels first
    assert same.shape == (2, 5, 3, 16, 16) and same.dtype == torch.float32
    assert torch.equal(same, torch.from_numpy(img).permute(0, 1, 4, 2, 3).float() / 255.0)
    # alternating black/white columns: antialiased 2x shrinking averages them (0.5); point sampling would not
    stripes = np.zeros((32, 32, 3), np.uint8)
    stripes[:, ::2] = 255
    half = rgb_to_model_input(stripes, 16)
    assert half.shape == (3, 16, 16)
    assert torch.allclose(half[:, 2:-2, 2:-2], torch.full((3, 12, 12), 0.5), atol=1e-3)
    flat = rgb_to_model_input(np.full((128, 128, 3), 77, np.uint8), 64)
    assert torch.allclose(flat, torch.full_like(flat, 77 / 255.0), atol=1e-6)
    with pytest.raises(ValueError, match="uint8"):
        rgb_to_model_input(img.astype(np.float32), 8)
    with pytest.raises(ValueError, match=r"\[\.\.\., H, W, 3\]"):
        rgb_to_model_input(img[..., :2], 8)
    with pytest.raises(ValueError, match="positive"):
        rgb_to_model_input(img, 0)


def test_nearest_and_intrinsics():
    from dlp3d.core.geometry.camera import intrinsics_from_fovy

    labels = torch.arange(64).reshape(8, 8)  # every pixel its own label
    small = resize_nearest(labels, 4)
    assert small.dtype == labels.dtype and small.shape == (4, 4)
    assert set(small.flatten().tolist()) <= set(labels.flatten().tolist())  # no label invented by averaging
    assert small[0, 0] == labels[1, 1] or small[0, 0] == labels[0, 0]
    assert torch.equal(resize_nearest(labels, 8), labels)
    K = torch.from_numpy(intrinsics_from_fovy(45.0, 128, 128)).float()
    K64 = scale_intrinsics(K, (128, 128), 64)
    assert torch.allclose(K64, torch.from_numpy(intrinsics_from_fovy(45.0, 64, 64)).float(), atol=1e-4)
    # a point projects to the same place in image-fraction coordinates at both sizes
    p = torch.tensor([0.1, -0.05, 1.3])
    u128, u64 = (K @ p)[:2] / p[2], (K64 @ p)[:2] / p[2]
    assert torch.allclose((u128 + 0.5) / 128, (u64 + 0.5) / 64, atol=1e-6)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    pytest.importorskip("robosuite")
    from dlp3d.policy.demos import collect_demos
    from dlp3d.policy.frames.extract import extract_frames
    from dlp3d.policy.frames.store import FrameStore

    d = tmp_path_factory.mktemp("data") / "mimicgen" / "stack"  # the registered datasets' layout
    collect_demos("stack", 1, d / "demos.hdf5", seed=0, progress=False)
    extract_frames(
        d / "demos.hdf5", d / "frames", resolutions=(8,), image_size=48, with_labels=False, progress=False
    )
    return FrameStore(d / "frames")


@pytest.mark.slow
def test_dataset_tokens_and_live_capture_share_the_resize(store):
    from dlp3d.core.data.registry import load_dataset
    from dlp3d.core.models.registry import get_model_entry
    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train.config import DatasetInfo
    from dlp3d.policy.data import MimicGenRGBDFrames
    from dlp3d.policy.envs import capture_cameras, make_env
    from dlp3d.policy.tokens_dataset import Representation

    cfg = get_run_config("2d-dlp", "mimicgen-rgbd", "smoke")
    s = cfg.model.image_size
    assert s == 32 and store.manifest["image_size"] == [48, 48]  # capture != model size
    model = get_model_entry("2d-dlp").build(cfg.model, DatasetInfo("mimicgen-rgbd", "rgbd", 4, (s, s)))
    rep = Representation("2d-dlp", model, image_size=s, cameras=tuple(store.cameras), checkpoint="t")

    ds = MimicGenRGBDFrames(None, "train", camera="agentview", frames_dir=store.root, image_size=s)
    native = MimicGenRGBDFrames(None, "train", camera="agentview", frames_dir=store.root)
    i = len(ds) // 2
    sample, full = ds[i], native[i]
    assert sample["x"].shape == (4, s, s) and full["x"].shape == (4, 48, 48)
    assert sample["labels"].shape == (s, s) and sample["valid"].shape == (1, s, s)
    # training data == what the token dataset / the rollout feeds the frozen model, bit for bit
    demo, t = ds.locate(i)
    rgb = store.rgbd(demo, t)["rgb"][None]  # [1, V, H, W, 3], all cameras as captured
    assert torch.equal(rep.images_to_input(rgb)[0, 0], sample["rgb"])
    assert torch.equal(sample["x"][:3], sample["rgb"])
    assert torch.allclose(sample["rgb"].mean(), full["rgb"].mean(), atol=0.02)  # the same picture, smaller
    # the live capture goes through the same function to the same size
    env = make_env("stack", seed=0, image_size=48)
    try:
        env.reset()
        live = np.stack([c.rgb for c in capture_cameras(env).values()])[None]
    finally:
        env.close()
    x = rep.images_to_input(live)
    assert x.shape == (1, 1, 3, s, s) and torch.equal(x[0, 0], rgb_to_model_input(live[0, 0], s))
    # the registered dataset forwards the option, and the 2D model's size check accepts the resized images
    reg = load_dataset("mimicgen-rgbd", "train", root=store.root.parents[2], task="stack", image_size=s)
    assert reg[0]["x"].shape == (4, s, s)
    with pytest.raises(ValueError, match="image_size"):
        MimicGenRGBDFrames(None, "train", frames_dir=store.root, image_size=0)


def test_protocol_trains_2d_models_at_their_size(tmp_path):
    """The protocol's representation run config asks the dataset for the model's image side."""
    from dlp3d.eval.protocols.policy import get_suite_preset, representation_run_config

    for preset, size in (("cpu", 64), ("paper", 64), ("smoke", 32)):
        sp = get_suite_preset(preset)
        assert sp.image_size > size or preset == "smoke"  # captures are larger than the model's images
        for method in ("2d-dlp", "2d-dlp-mv"):
            cfg = representation_run_config(method, "stack", preset, sp, tmp_path, tmp_path, [])
            assert cfg.model.image_size == size and cfg.data.options["image_size"] == size
        cfg = representation_run_config(
            "2d-dlp", "stack", preset, sp, tmp_path, tmp_path, ["model.image_size=128"]
        )
        assert cfg.data.options["image_size"] == 128  # a user's model size is what the data is resized to
        vc = representation_run_config("3d-dlp", "stack", preset, sp, tmp_path, tmp_path, [])
        assert "image_size" not in vc.data.options and vc.data.resolution == sp.resolution
