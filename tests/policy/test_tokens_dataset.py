"""Token trajectories from a real (tiny) frame extraction: shapes, caching, corruption, voxel episodes."""

import os

import pytest
import torch

os.environ.setdefault("MUJOCO_EGL_DEVICE_ID", "0")  # see test_rollout.py
pytest.importorskip("robosuite")

from dlp3d.core.io import CorruptFileError  # noqa: E402
from dlp3d.core.models.registry import get_model_entry, list_models  # noqa: E402
from dlp3d.core.presets import get_run_config  # noqa: E402
from dlp3d.core.train.config import DatasetInfo  # noqa: E402
from dlp3d.policy.tokens_dataset import Representation, build_token_episodes, voxel_episodes  # noqa: E402

pytestmark = pytest.mark.slow  # expensive module fixtures (envs, demos, trained models, subprocesses)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from dlp3d.policy.demos import collect_demos
    from dlp3d.policy.frames.extract import extract_frames
    from dlp3d.policy.frames.store import FrameStore

    d = tmp_path_factory.mktemp("frames")
    collect_demos("stack", 1, d / "demos.hdf5", seed=0, progress=False)
    extract_frames(
        d / "demos.hdf5", d / "frames", resolutions=(8,), image_size=32, with_labels=False, progress=False
    )
    return FrameStore(d / "frames")


def _rep(method, store):
    cfg = get_run_config("2d-dlp", "2d-generic-shapes", "smoke")
    s = cfg.model.image_size
    torch.manual_seed(0)
    model = get_model_entry("2d-dlp").build(cfg.model, DatasetInfo("x", "rgbd", 3, (s, s)))
    return Representation(method, model, image_size=s, cameras=tuple(store.cameras), checkpoint="test")


@pytest.mark.parametrize("method", ["2d-dlp", "2d-dlp-mv"])
def test_token_episodes_and_cache(store, method, tmp_path):
    rep = _rep(method, store)
    eps = build_token_episodes(rep, store, batch_size=32, cache_dir=tmp_path, progress=False)
    tr = store.trajectory(store.demos[0])
    n = int(tr["frames"])
    m = rep.model.cfg.n_particles * (2 if method == "2d-dlp-mv" else 1)
    f = 6 + rep.model.cfg.d_obj + (2 if method == "2d-dlp-mv" else 0)
    e = eps[0]
    assert e["particles"].shape == (n, m, f) and e["proprio"].shape == (n, 10) and e["action"].shape == (n, 7)
    assert torch.equal(e["action"], torch.as_tensor(tr["actions"]).float())
    assert torch.isfinite(e["particles"]).all() and e["particles"][..., 5].min() >= 0  # z_t in [0, 1]
    # the scene changes over the demo, so do the tokens
    assert not torch.allclose(e["particles"][0], e["particles"][-1])
    # second call: cache hit, identical
    again = build_token_episodes(rep, store, cache_dir=tmp_path, progress=False)
    assert torch.equal(again[0]["particles"], e["particles"])
    st = next(tmp_path.glob("*.safetensors"))
    st.write_bytes(st.read_bytes()[:-10])
    with pytest.raises(CorruptFileError, match="checksum"):
        build_token_episodes(rep, store, cache_dir=tmp_path, progress=False)


def test_voxel_episodes(store):
    eps = voxel_episodes(store, 8, progress=False)
    v = eps[0]["voxels"]
    assert v.dtype == torch.uint8 and v.shape[1:] == (3, 8, 8, 8) and v.shape[0] == eps[0]["action"].shape[0]
    assert v.float().sum() > 0


@pytest.mark.skipif("3d-dlp-vc" not in list_models(), reason="3D-DLP-VC is not registered in this checkout")
def test_token_episodes_3d(store):
    cfg = get_run_config("3d-dlp-vc", "mimicgen", "smoke", ["data.resolution=8"])
    model = get_model_entry("3d-dlp-vc").build(cfg.model, DatasetInfo("x", "voxels", 3, (8, 8, 8)))
    rep = Representation("3d-dlp", model, resolution=8, cameras=tuple(store.cameras))
    eps = build_token_episodes(rep, store, progress=False)
    assert eps[0]["particles"].shape[-1] == 6 + 2 + model.cfg.d_obj
    assert torch.all(eps[0]["particles"][..., 6] == 0)  # the unused depth column of voxel tokens
    # imagined-plan decoding: tokens of 5 slots back to voxel grids
    dec = rep.decode_tokens(eps[0]["particles"][:5], eps[0]["bg"][:5])
    assert dec["recon"].shape == (5, 3, 8, 8, 8) and torch.isfinite(dec["recon"]).all()
    # with the particles' summed alphas, which a recording draws the imagined objects from
    assert dec["fg_cover"].shape == (5, 1, 8, 8, 8) and (dec["fg_cover"] >= 0).all()


def test_representation_load_reads_the_trained_run(store, tmp_path):
    # the protocol's representation run (smoke, 1 step) on the test frames, loaded the way rollouts and
    # scripts/policy_action_fit.py load it: the image side comes from the run's config
    from dlp3d.core.train import load_trained, train
    from dlp3d.eval.protocols.policy import get_suite_preset, representation_run_config

    data = tmp_path / "data"
    (data / "mimicgen" / "stack").mkdir(parents=True)
    (data / "mimicgen" / "stack" / "frames").symlink_to(store.root)  # the data root layout the protocol uses
    cfg = representation_run_config(
        "2d-dlp", "stack", "smoke", get_suite_preset("smoke"), store.root, data, ["train.steps=1"]
    )
    res = train(cfg, tmp_path / "rep", progress=False)
    rep = Representation.load("2d-dlp", tmp_path / "rep", cameras=tuple(store.cameras), device="cpu")
    assert rep.image_size == cfg.model.image_size and rep.checkpoint == str(tmp_path / "rep")
    assert not rep.model.training and rep.cameras == tuple(store.cameras)
    ref, _ = load_trained(res.checkpoint, device="cpu")
    for (k, a), (_, b) in zip(rep.model.state_dict().items(), ref.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    with pytest.raises(ValueError, match="'mimicgen-rgbd', not on robot voxel frames"):
        Representation.load("3d-dlp", tmp_path / "rep", device="cpu")  # 3d-dlp needs a voxel box
