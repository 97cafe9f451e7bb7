"""One workspace box for a voxel representation: its training frames, its token trajectories and the live
rollout frames (a real tiny 3D-DLP-VC trained one step on tight-crop frames of real demos)."""

import os

import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_EGL_DEVICE_ID", "0")  # see test_rollout.py
pytest.importorskip("robosuite")

from dlp3d.core.models.registry import list_models  # noqa: E402
from dlp3d.core.presets import get_run_config  # noqa: E402
from dlp3d.policy.frames.refuse import crop_box  # noqa: E402
from dlp3d.policy.workspace import box_of_run_config, task_workspace, workspace_of_checkpoint  # noqa: E402

pytestmark = pytest.mark.skipif("3d-dlp-vc" not in list_models(), reason="3D-DLP-VC is not registered")

TIGHT = crop_box("stack", "tight")
FULL = ((-0.3, -0.3, 0.79), (0.3, 0.3, 1.39))  # stack's TaskSpec box (hand-copied: the test pins it)


@pytest.fixture(scope="module")
def tight_run(tmp_path_factory):
    """(data root, full frames, tight frames, a 3D-DLP-VC run folder trained on the tight frames)."""
    from dlp3d.core.train import train
    from dlp3d.policy.demos import collect_demos
    from dlp3d.policy.frames.extract import extract_frames
    from dlp3d.policy.frames.refuse import refuse_frames
    from dlp3d.policy.frames.store import FrameStore

    root = tmp_path_factory.mktemp("ws")
    task = root / "mimicgen" / "stack"
    collect_demos("stack", 1, task / "demos.hdf5", seed=0, progress=False)
    extract_frames(
        task / "demos.hdf5",
        task / "frames",
        resolutions=(8,),
        image_size=32,
        with_labels=False,
        progress=False,
    )
    refuse_frames(task / "frames", task / "frames-tight", *TIGHT, progress=False)
    cfg = get_run_config(
        "3d-dlp-vc",
        "mimicgen",
        "smoke",
        [
            "data.options.crop=tight",
            f"data.root={root}",
            "data.resolution=8",
            "data.val_split=train",
            "train.steps=1",
        ],
    )
    run = root / "run"
    train(cfg, run, resume=True, progress=False)
    return root, FrameStore(task / "frames"), FrameStore(task / "frames-tight"), run


@pytest.mark.slow
def test_box_rules_of_run_configs(tight_run):
    _, full, tight, run = tight_run
    ws = workspace_of_checkpoint(run)  # a tight-crop checkpoint config -> the tight box
    assert (ws.crop, ws.pmin, ws.pmax) == ("tight", TIGHT[0], TIGHT[1])
    plain = get_run_config("3d-dlp-vc", "mimicgen", "smoke")
    ws = box_of_run_config(plain)
    assert (ws.task, ws.crop, ws.pmin, ws.pmax) == ("stack", None, *FULL)
    # a frames_dir decides by its manifest: the tight store's box is recognised as the named crop
    via_dir = box_of_run_config(
        get_run_config("3d-dlp-vc", "mimicgen", "smoke", [f"data.options.frames_dir={tight.root}"])
    )
    assert via_dir.crop == "tight" and via_dir.same_box(*TIGHT)
    # crop named but frames fused elsewhere: refused
    bad = get_run_config(
        "3d-dlp-vc", "mimicgen", "smoke", ["data.options.crop=tight", f"data.options.frames_dir={full.root}"]
    )
    with pytest.raises(ValueError, match="fused onto"):
        box_of_run_config(bad)
    with pytest.raises(ValueError, match="no robot workspace"):
        box_of_run_config(get_run_config("3d-dlp-vc", "generic-shapes-rgb", "smoke"))
    assert task_workspace("stack").same_box(*FULL) and not task_workspace("stack").same_box(*TIGHT)


@pytest.mark.slow
def test_tokens_and_live_frames_use_the_checkpoints_box(tight_run):
    from dlp3d.policy.demos.hdf5 import DemoFile
    from dlp3d.policy.ec_diffuser import ECDiffuserPolicy, get_policy_preset
    from dlp3d.policy.envs import make_env_from_args
    from dlp3d.policy.frames.extract import load_model_file
    from dlp3d.policy.rollout import ParticleAgent
    from dlp3d.policy.tokens_dataset import Representation, build_token_episodes

    root, full, tight, run = tight_run
    rep = Representation.load("3d-dlp", run, resolution=8, cameras=tuple(tight.cameras), device="cpu")
    assert rep.workspace.same_box(*TIGHT)
    with pytest.raises(ValueError, match="trained on 8\\^3 grids"):
        Representation.load("3d-dlp", run, resolution=16, device="cpu")
    # training tokens: the tight frames are accepted, the full-box frames refused
    eps = build_token_episodes(rep, tight, progress=False)
    with pytest.raises(ValueError, match="re-fuse them onto its box"):
        build_token_episodes(rep, full, progress=False)
    # live: the demo's first state in an env, observed by the agent the rollouts use
    demo = tight.demos[0]
    with DemoFile(tight.manifest["source"]["file"]) as df:
        env = make_env_from_args(df.env_args, render_cameras=True, image_size=32)
        d = df.load(demo)
    try:
        load_model_file(env, d.model_file)
        env.sim.set_state_from_flattened(d.states[0])
        env.sim.forward()
        mcfg, _ = get_policy_preset("smoke", "stack")
        pol = ECDiffuserPolicy(mcfg.replace(particle_dim=eps[0]["particles"].shape[-1], bg_dim=0))
        obs, ctx = ParticleAgent(rep, pol).observe(env)
        np.testing.assert_array_equal(ctx["pmin"], TIGHT[0])
        np.testing.assert_array_equal(ctx["pmax"], TIGHT[1])
        # the live grid is the stored tight frame of the same state: same box, same voxelisation
        v = tight.voxels(demo, 0, 8)
        np.testing.assert_array_equal(ctx["grid"][3], v["occ"][0])
        assert not np.array_equal(full.voxels(demo, 0, 8)["occ"][0], v["occ"][0])
        assert np.abs(ctx["grid"][:3] - v["rgb"]).max() <= 0.5 / 255 + 1e-6  # stored colours are uint8
        x = torch.from_numpy(v["rgb"][None])
        tk, _ = rep.encode(x, torch.from_numpy(v["occ"][None]))
        torch.testing.assert_close(eps[0]["particles"][:1], tk)
        torch.testing.assert_close(obs["particles"], tk, atol=2e-3, rtol=0)  # (up to that rounding)
    finally:
        env.close()
