"""Frames: fused + voxelised live frames (table height, camera alignment) and the resumable extraction."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dlp3d.core.data.registry import DatasetUnavailableError, load_dataset
from dlp3d.core.geometry import fuse_views
from dlp3d.core.io import CorruptFileError
from dlp3d.policy.data import MimicGenTrajectories
from dlp3d.policy.demos import Demo, write_demos
from dlp3d.policy.demos.scripted import make_scripted_policy
from dlp3d.policy.envs import env_args, make_env, proprio
from dlp3d.policy.frames import FrameStore, extract_frames, frame_from_env

pytestmark = pytest.mark.slow  # expensive module fixtures (envs, demos, trained models, subprocesses)


def test_table_plane_height_and_camera_alignment():
    env = make_env("stack", seed=2, render_cameras=True, image_size=128)
    try:
        fr = frame_from_env(env, (64,))
    finally:
        env.close()
    g = fr.grids[64]
    vz = float(g.voxel_size[2])
    # table surface: top occupied background voxel of each column in the central, object-free region
    D, H, W = g.shape
    xs = g.pmin[0] + (np.arange(W) + 0.5) * g.voxel_size[0]
    ys = g.pmin[1] + (np.arange(H) + 0.5) * g.voxel_size[1]
    zs = g.pmin[2] + (np.arange(D) + 0.5) * vz
    table = (g.labels == 0) & g.occupancy & (zs[:, None, None] < 0.85)
    cols = table.any(0) & (np.abs(xs)[None, :] < 0.25) & (np.abs(ys)[:, None] < 0.25)
    top = np.where(table, np.arange(D)[:, None, None], -1).max(0)[cols]
    assert cols.sum() > 500
    assert abs(np.median(zs[top]) - 0.80) <= vz, (np.median(zs[top]), vz)
    # each camera alone puts the table at its true height, and the two clouds of the red cube coincide
    clouds = {}
    for name, c in fr.cameras.items():
        cl, _ = fuse_views([c.depth], [c.K], [c.T_wc], [c.rgb], [fr.labels[name]])
        p, lab = cl.points, cl.labels
        flat = (
            (lab == 0) & (np.abs(p[:, 0]) < 0.25) & (np.abs(p[:, 1]) < 0.25) & (np.abs(p[:, 2] - 0.8) < 0.03)
        )
        assert abs(np.median(p[flat, 2]) - 0.80) < vz / 2, name
        clouds[name] = p[lab == 1]
    a, s = clouds["agentview"], clouds["sideview"]
    assert len(a) > 20 and len(s) > 5
    assert np.median(cKDTree(a).query(s)[0]) < vz
    assert g.labels[g.occupancy].max() >= 2  # both cubes are labelled in the grid


def _short_demo(env, seed: int, steps: int, name: str) -> Demo:
    from dlp3d.policy.envs import seed_env

    obs = seed_env(env, seed)
    pol = make_scripted_policy("stack", env, seed=seed)
    pol.reset(env)
    states, actions, eef = [], [], []
    for _ in range(steps):
        a = pol.act(env)
        states.append(np.array(env.sim.get_state().flatten()))
        eef.append(obs["robot0_eef_pos"].copy())
        actions.append(a)
        obs, *_ = env.step(a)
    T = len(actions)
    return Demo(
        name=name,
        actions=np.array(actions),
        states=np.array(states),
        rewards=np.zeros(T),
        dones=np.r_[np.zeros(T - 1), 1].astype(np.int64),
        obs={"robot0_eef_pos": np.array(eef)},
        model_file=env.sim.model.get_xml(),
        attrs={"seed": seed},
    )


@pytest.fixture(scope="module")
def extraction(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    env = make_env("stack", seed=0, render_cameras=False)
    demos = [_short_demo(env, 1, 4, "demo_0"), _short_demo(env, 2, 3, "demo_1")]
    args = env_args(env)
    env.close()
    src = root / "mimicgen" / "stack" / "demos.hdf5"
    write_demos(src, demos, args, masks={"train": ["demo_0", "demo_1"]}, attrs={"dlp3d_summary": "{}"})
    out = root / "mimicgen" / "stack" / "frames"
    first = extract_frames(src, out, resolutions=(32, 16), image_size=48, max_demos=1, progress=False)
    sha0 = FrameStore(out).manifest["shards"]["demo_0"]["sha256"]
    second = extract_frames(src, out, resolutions=(32, 16), image_size=48, progress=False)
    return root, src, out, demos, first, second, sha0


def test_extraction_resumes_after_interruption(extraction):
    _, _, out, demos, first, second, sha0 = extraction
    assert first["demos"] == 1 and first["frames"] == 4
    assert second["resumed"] == 1 and second["extracted_now"] == 3 and second["frames"] == 7
    st = FrameStore(out)
    assert st.manifest["complete"] and st.manifest["shards"]["demo_0"]["sha256"] == sha0
    assert st.manifest["source"]["kind"] == "scripted" and st.manifest["source"]["env_name"] == "Stack"


def test_stored_frames_content(extraction):
    _, _, out, demos, *_ = extraction
    st = FrameStore(out)
    v = st.voxels("demo_0", 2, 32)
    assert v["rgb"].shape == (3, 32, 32, 32) and v["occ"].shape == (1, 32, 32, 32)
    assert v["occ"].sum() > 100 and set(np.unique(v["labels"])) >= {-1, 0, 1, 2}
    assert np.all((v["labels"] >= 0) == (v["occ"][0] > 0))  # labels exactly where occupied
    assert np.all(v["rgb"][:, v["occ"][0] == 0] == 0)  # empty voxels have RGB 0
    assert st.voxels("demo_0", 0, 16)["occ"].shape == (1, 16, 16, 16)
    im = st.rgbd("demo_1", 1)
    assert (
        im["rgb"].shape == (2, 48, 48, 3) and im["depth"].shape == (2, 48, 48) and im["K"].shape == (2, 3, 3)
    )
    assert np.all(np.isfinite(im["depth"])) and im["T_wc"].shape == (2, 4, 4)
    tr = st.trajectory("demo_0")
    np.testing.assert_allclose(tr["actions"], demos[0].actions, atol=1e-6)
    # exact at t = 0; later robosuite's observation lags the state by one 2 ms substep (see test_demos)
    np.testing.assert_allclose(tr["proprio"][0, :3], demos[0].obs["robot0_eef_pos"][0], atol=1e-5)
    np.testing.assert_allclose(tr["proprio"][:, :3], demos[0].obs["robot0_eef_pos"], atol=1e-3)
    with pytest.raises(KeyError, match="no 64\\^3 grids"):
        st.voxels("demo_0", 0, 64)


def test_other_settings_are_refused(extraction):
    _, src, out, *_ = extraction
    with pytest.raises(ValueError, match="other settings.*overwrite"):
        extract_frames(src, out, resolutions=(8,), image_size=48, progress=False)


def test_corrupt_shard_is_detected(extraction, tmp_path):
    import shutil

    _, _, out, *_ = extraction
    copy = tmp_path / "frames"
    shutil.copytree(out, copy)
    shard = copy / "shards" / "demo_1.h5"
    raw = bytearray(shard.read_bytes())
    shard.write_bytes(bytes(raw[: len(raw) // 2]))
    with pytest.raises(CorruptFileError, match="demo_1.h5.*SHA-256"):
        FrameStore(copy).voxels("demo_1", 0, 32)
    with pytest.raises(CorruptFileError, match="demo_1.h5.*truncated or corrupt"):
        FrameStore(copy, verify=False).voxels("demo_1", 0, 32)


def test_registered_datasets_return_contract_samples(extraction):
    root, *_ = extraction
    ds = load_dataset("mimicgen", "train", root=root, task="stack", resolution=32)
    assert len(ds) == 7 and ds.source["kind"] == "scripted"
    s = ds[3]
    assert set(s) == {"x", "occ", "labels", "index"}
    assert s["x"].shape == (3, 32, 32, 32) and s["x"].dtype.is_floating_point and s["labels"].dtype.is_signed
    assert str(s["labels"].dtype) == "torch.int64" and s["index"] == 3
    occ = load_dataset("mimicgen-occ", "train", root=root, task="stack", resolution=16, stride=2)
    assert len(occ) == 4 and occ[0]["x"].shape == (1, 16, 16, 16)
    rgbd = load_dataset("mimicgen-rgbd", "train", root=root, task="stack", camera="all")
    r = rgbd[0]
    assert r["x"].shape == (2, 4, 48, 48) and r["K"].shape == (2, 3, 3) and r["valid"].all()
    assert 0 <= float(r["x"][:, 3].min()) and float(r["x"][:, 3].max()) <= 1
    one = load_dataset("mimicgen-rgbd", "train", root=root, task="stack", camera="sideview")[0]
    assert one["x"].shape == (4, 48, 48) and one["labels"].shape == (48, 48)
    each = load_dataset("mimicgen-rgbd", "train", root=root, task="stack", camera="each")
    assert len(each) == 14
    with pytest.raises(DatasetUnavailableError, match="holds no demos"):
        load_dataset("mimicgen", "val", root=root, task="stack", resolution=32)
    with pytest.raises(DatasetUnavailableError, match="dlp3d-eval data demos --task square"):
        load_dataset("mimicgen", "train", root=root, task="square")
    tr = MimicGenTrajectories(root, "train", task="stack")
    assert len(tr) == 2 and tr[1]["actions"].shape == (3, 7) and tr[1]["proprio"].shape == (3, 10)
    chunks = list(tr.iter_voxels(0, resolution=16, batch=3))
    assert [c[0] for c in chunks] == [0, 3] and chunks[0][1].shape == (3, 4, 16, 16, 16)


def test_live_proprio_matches_stored(extraction):
    _, src, out, demos, *_ = extraction
    from dlp3d.policy.demos import open_demos
    from dlp3d.policy.envs import make_env_from_args

    with open_demos(src) as f:
        env = make_env_from_args(f.env_args, render_cameras=False)
    try:
        env.sim.set_state_from_flattened(demos[1].states[2])
        env.sim.forward()
        np.testing.assert_allclose(
            FrameStore(out).trajectory("demo_1")["proprio"][2], proprio(env), atol=1e-6
        )
    finally:
        env.close()


def test_refuse_onto_a_tighter_box_matches_fusing_the_stored_images(extraction):
    from dlp3d.policy.envs.capture import CameraFrame
    from dlp3d.policy.frames.fuse import fuse_capture
    from dlp3d.policy.frames.refuse import crop_box, refuse_frames

    root, _, out, *_ = extraction
    pmin, pmax = crop_box("stack", "tight")
    dst = root / "mimicgen" / "stack" / "frames-tight"
    s = refuse_frames(out, dst, pmin, pmax, progress=False)
    assert s["demos"] == 2 and s["frames"] == 7
    a, b = FrameStore(out), FrameStore(dst)
    assert b.manifest["workspace"]["pmin"] == list(pmin) and b.resolutions == [32, 16]
    assert b.manifest["refused_from"]["manifest_sha256"] == a.manifest["checksum"]
    assert b.manifest["splits"] == a.manifest["splits"] and b.manifest["complete"]
    im = a.rgbd("demo_1", 2)
    np.testing.assert_array_equal(b.rgbd("demo_1", 2)["rgb"], im["rgb"])  # images copied unchanged
    cams = {
        c: CameraFrame(c, im["rgb"][v], im["depth"][v], im["K"][v], im["T_wc"][v])
        for v, c in enumerate(a.cameras)
    }
    seg = a.shard("demo_1")["seg"][2]
    labels = {c: seg[v].astype(np.int64) for v, c in enumerate(a.cameras)}
    _, grids, *_ = fuse_capture(cams, np.asarray(pmin), np.asarray(pmax), (32,), labels)
    v = b.voxels("demo_1", 2, 32)
    np.testing.assert_array_equal(v["occ"][0] > 0, grids[32].grid[3] > 0)
    # a tighter box at the same resolution: the cubes take more voxels than in the full box
    cube = lambda st: int((st.voxels("demo_1", 2, 32)["labels"] == 1).sum())  # noqa: E731
    assert cube(b) > cube(a)  # (at these 48² test images the point density, not the box, limits it)
    ds = load_dataset("mimicgen", "train", root=root, task="stack", resolution=32, crop="tight")
    assert len(ds) == 7 and ds.label_groups == {"table": [0], "object1": [1], "object2": [2], "robot": [3]}
    assert ds.robot_label == 3
    with pytest.raises(DatasetUnavailableError, match="data refuse --task stack_three --crop tight"):
        load_dataset("mimicgen", "train", root=root, task="stack_three", resolution=32, crop="tight")
    with pytest.raises(KeyError, match="unknown crop"):
        load_dataset("mimicgen", "train", root=root, task="stack", resolution=32, crop="nope")
    # resumable: a second call finds everything done and leaves the shards as they are
    again = refuse_frames(out, dst, pmin, pmax, progress=False)
    assert again["frames"] == 7 and FrameStore(dst).manifest["shards"] == b.manifest["shards"]


def test_refuse_with_worker_processes_writes_the_same_shards(extraction, tmp_path):
    from dlp3d.policy.frames.refuse import crop_box, refuse_frames

    _, _, out, *_ = extraction
    pmin, pmax = crop_box("stack", "tight")
    one = refuse_frames(out, tmp_path / "one", pmin, pmax, progress=False, resolutions=(16,))
    two = refuse_frames(out, tmp_path / "two", pmin, pmax, progress=False, resolutions=(16,), workers=2)
    assert one["frames"] == two["frames"] == 7
    a, b = FrameStore(tmp_path / "one").manifest, FrameStore(tmp_path / "two").manifest
    assert list(a["shards"]) == list(b["shards"]) == ["demo_0", "demo_1"]  # the source's order
    assert a["shards"] == b["shards"]  # every shard's checksum equal
    with pytest.raises(ValueError, match="workers"):
        refuse_frames(out, tmp_path / "three", pmin, pmax, progress=False, workers=0)


def test_recon_makes_the_presets_crop_from_stored_frames(extraction, tmp_path):
    """`dlp3d-eval recon --dataset mimicgen --preset cpu` on frames without the tight crop: with generation
    off, a skip that names the refuse command; with it on, the crop is made (no rendering) and the job
    runs."""
    import shutil

    from dlp3d.eval.protocols.recon import plan_recon

    root, src, out, *_ = extraction
    task = tmp_path / "data" / "mimicgen" / "stack"
    task.mkdir(parents=True)
    shutil.copy(src, task / "demos.hdf5")
    shutil.copytree(out, task / "frames")
    kw = dict(data_root=str(tmp_path / "data"), record=False, progress=False)
    plan = plan_recon(["mimicgen"], ["3d-dlp-vc"], 1, "cpu", str(tmp_path / "runs"), generate=False, **kw)
    assert not plan.jobs and "data refuse --task stack --crop tight" in plan.skipped[0].reason
    assert not (task / "frames-tight").exists()
    plan = plan_recon(["mimicgen"], ["3d-dlp-vc"], 1, "cpu", str(tmp_path / "runs"), **kw)
    assert len(plan.jobs) == 1 and ("mimicgen (tight crop)" in dict(plan.generated))
    made = FrameStore(task / "frames-tight")
    assert made.manifest["complete"] and made.resolutions == [32, 16]  # the stored frames' grids
    assert FrameStore(task / "frames").manifest == FrameStore(out).manifest  # the frames kept as made
