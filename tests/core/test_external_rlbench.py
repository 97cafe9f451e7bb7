"""RLBench demo folders without RLBench: one episode written in the real layout (per-camera RGB PNGs,
RGB-encoded depth PNGs, ``low_dim_obs.pkl`` pickled from stand-in classes under the ``rlbench`` module path,
``variation_descriptions.pkl``), PyRep's camera conventions (negative focal lengths, CoppeliaSim axes)."""

from __future__ import annotations

import pickle
import sys
import types

import numpy as np
import pytest
from PIL import Image

from dlp3d.core.data.external import rlbench_demos as rb
from dlp3d.core.data.format import read_manifest, read_voxel_sample, verify_dataset
from dlp3d.core.data.readers import VoxelDataset
from dlp3d.core.io import CorruptFileError

S = 8  # image side
TABLE_Z = 0.752


def _look_at(eye, target):
    """OpenCV camera-to-world looking from ``eye`` at ``target`` (x right, y down, z forward)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0, 0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = eye
    return T


CAMS = {
    "front": _look_at(np.array([1.3, 0.0, 1.6]), [0.3, 0, TABLE_Z]),
    "overhead": _look_at(np.array([0.3, 0.01, 1.8]), [0.3, 0, TABLE_Z]),
    "left_shoulder": _look_at(np.array([0.2, 0.6, 1.5]), [0.3, 0, TABLE_Z]),
    "right_shoulder": _look_at(np.array([0.2, -0.6, 1.5]), [0.3, 0, TABLE_Z]),
}
NEAR, FAR = 0.01, 4.5
F = np.diag([-1.0, -1.0, 1.0, 1.0])


def _pyrep_K():
    f = -S / (2 * np.tan(np.radians(40) / 2))  # PyRep: negative focal lengths, principal point res / 2
    return np.array([[f, 0, S / 2], [0, f, S / 2], [0, 0, 1.0]])


def _plane_depth(T_cv, K_cv):
    """z-depth of the table plane z = TABLE_Z per pixel (integer pixel centres)."""
    v, u = np.mgrid[0:S, 0:S].astype(float)
    rays = np.stack([(u - K_cv[0, 2]) / K_cv[0, 0], (v - K_cv[1, 2]) / K_cv[1, 1], np.ones_like(u)], -1)
    rw = rays @ T_cv[:3, :3].T
    return (TABLE_Z - T_cv[2, 3]) / rw[..., 2]


def _pyrep_pointcloud(depth, extrinsics, intrinsics):
    """PyRep's VisionSensor.pointcloud_from_depth_and_camera_params, restated from its documented math."""
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(float)
    pc = np.stack([u * depth, v * depth, depth], -1).reshape(-1, 3)
    R, C = extrinsics[:3, :3], extrinsics[:3, 3:4]
    ext = np.concatenate([R.T, -R.T @ C], 1)
    P = np.concatenate([intrinsics @ ext, [[0, 0, 0, 1.0]]])
    Pinv = np.linalg.inv(P)[:3]
    return (np.concatenate([pc, np.ones((len(pc), 1))], 1) @ Pinv.T).reshape(H, W, 3)


@pytest.fixture
def rlbench_modules(monkeypatch):
    """Classes under RLBench's real module paths, so the pickle refers to rlbench.demo.Demo etc."""
    mods = {}
    for name in ("rlbench", "rlbench.demo", "rlbench.backend", "rlbench.backend.observation"):
        mods[name] = types.ModuleType(name)
        monkeypatch.setitem(sys.modules, name, mods[name])

    class Demo:
        def __init__(self, observations, random_seed=None, num_reset_attempts=None):
            self._observations = observations
            self.random_seed = random_seed
            self.num_reset_attempts = num_reset_attempts

    class Observation:
        def __init__(self, **kw):
            self.__dict__.update(kw)

    for cls, mod in ((Demo, "rlbench.demo"), (Observation, "rlbench.backend.observation")):
        cls.__module__, cls.__qualname__ = mod, cls.__name__
        setattr(mods[mod], cls.__name__, cls)
    return Demo, Observation


def _write_episode(root, Demo, Observation, n_steps=2, task="close_jar"):
    ep = root / task / "variation0" / "episodes" / "episode0"
    K = _pyrep_K()
    K_cv = K.copy()
    K_cv[0, 0], K_cv[1, 1] = -K[0, 0], -K[1, 1]
    obs, depths = [], {}
    rng = np.random.default_rng(0)
    for i in range(n_steps):
        misc = {}
        for cam, T_cv in CAMS.items():
            d = _plane_depth(T_cv, K_cv)
            depths[(cam, i)] = d
            for kind, img in (
                ("rgb", rng.integers(0, 255, (S, S, 3), dtype=np.uint8)),
                ("depth", rb.encode_depth(d, NEAR, FAR)),
            ):
                (ep / f"{cam}_{kind}").mkdir(parents=True, exist_ok=True)
                Image.fromarray(img).save(ep / f"{cam}_{kind}" / f"{i}.png")
            misc[f"{cam}_camera_intrinsics"] = K
            misc[f"{cam}_camera_extrinsics"] = T_cv @ F  # PyRep's sensor pose: x, y mirrored
            misc[f"{cam}_camera_near"] = NEAR
            misc[f"{cam}_camera_far"] = FAR
        q = np.array([0.0, 1.0, 0.0, 0.0])  # gripper pointing down (x, y, z, w)
        obs.append(
            Observation(
                gripper_pose=np.array([0.3 + 0.05 * i, 0.0, 0.9, *q]),
                gripper_open=1.0 - i,
                misc=misc,
                front_rgb=None,
                joint_positions=np.zeros(7),
            )
        )
    (ep / "low_dim_obs.pkl").write_bytes(pickle.dumps(Demo(obs, random_seed=3)))
    (ep.parent.parent / "variation_descriptions.pkl").write_bytes(pickle.dumps(["close the red jar"]))
    return ep, depths


def test_depth_decoding_exact():
    rng = np.random.default_rng(0)
    code = rng.integers(0, 2**24, size=(5, 7))
    depth = NEAR + code / (2**24 - 1) * (FAR - NEAR)
    enc = rb.encode_depth(depth, NEAR, FAR)
    assert np.array_equal(
        (enc[..., 0].astype(int) << 16) | (enc[..., 1].astype(int) << 8) | enc[..., 2], code
    )
    assert np.abs(rb.decode_depth(enc, NEAR, FAR) - depth).max() < 1e-12
    assert rb.decode_depth(np.array([[[255, 255, 255]]], np.uint8), 0.5, 2.0)[0, 0] == 2.0
    with pytest.raises(ValueError, match="near < far"):
        rb.decode_depth(enc, 2.0, 1.0)


def test_episode_read_fuse_convert(tmp_path, rlbench_modules):
    ep_dir, depths = _write_episode(tmp_path / "src", *rlbench_modules)
    for name in list(sys.modules):  # the reader must not need rlbench
        if name.startswith("rlbench"):
            del sys.modules[name]
    (ep,) = rb.find_episodes(tmp_path / "src", "close_jar")
    obs = rb.load_demo(ep.path / "low_dim_obs.pkl")
    assert len(obs) == 2 and obs[0].rlbench_class == "rlbench.backend.observation.Observation"
    assert rb.load_descriptions(ep.path.parent.parent / "variation_descriptions.pkl") == ["close the red jar"]
    v = rb.read_step(ep, obs[1], 1)
    for k, cam in enumerate(rb.CAMERAS):
        # decoded depth = the known depth up to the 24-bit quantisation of (far - near)
        assert np.abs(v["depth"][k] - depths[(cam, 1)]).max() <= (FAR - NEAR) / (2**24 - 1)
        assert np.allclose(v["T_wc"][k], CAMS[cam]) and v["K"][k][0, 0] > 0
        # our back-projection (OpenCV camera) == PyRep's point cloud from its own K and extrinsics
        from dlp3d.core.geometry import backproject

        ours = backproject(v["depth"][k], v["K"][k], v["T_wc"][k]).cloud.points.reshape(S, S, 3)
        pyrep = _pyrep_pointcloud(
            v["depth"][k], obs[1].misc[f"{cam}_camera_extrinsics"], obs[1].misc[f"{cam}_camera_intrinsics"]
        )
        assert np.abs(ours - pyrep).max() < 1e-9
        assert np.abs(ours[..., 2] - TABLE_Z).max() < 1e-5  # every pixel on the table plane
    out = rb.convert_rlbench(
        tmp_path / "ds", tmp_path / "src", rb.RLBenchConfig(resolutions=[16]), progress=False
    )
    m = read_manifest(out)
    assert m["count"] == 2 and m["task"] == "close_jar" and verify_dataset(out) == 2
    s = read_voxel_sample(out / "vox_16x16x16" / "000000.npz")
    assert s.coords.shape[0] > 0 and s.meta["n_points"] == 4 * S * S and s.meta["n_outside"] < S * S
    # the table plane lands in the voxel layer of z = TABLE_Z
    layer = int((TABLE_Z - rb.WORKSPACE_PMIN[2]) / ((rb.WORKSPACE_PMAX[2] - rb.WORKSPACE_PMIN[2]) / 16))
    assert set(s.coords[:, 0].tolist()) == {layer}
    ds = VoxelDataset(out, "train", resolution=16)
    assert ds[0]["x"].shape == (3, 16, 16, 16) and ds[0]["occ"].sum() == s.coords.shape[0]
    tr = rb.RLBenchTrajectories(out, "all")
    t0 = tr[0]
    assert t0["proprio"].shape == (2, 10) and t0["actions"].shape == (2, 10)
    assert np.allclose(t0["proprio"][:, :3].numpy(), [[0.3, 0, 0.9], [0.35, 0, 0.9]])
    assert np.allclose(t0["proprio"][0, 3:9].numpy(), [-1, 0, 0, 0, 1, 0], atol=1e-6)  # R = diag(-1, 1, -1)
    assert t0["proprio"][:, 9].tolist() == [1.0, 0.0] and np.allclose(t0["actions"][0], t0["proprio"][1])
    assert t0["descriptions"] == ["close the red jar"] and tr.voxels(0, 1, 16)["rgbo"].shape == (
        4,
        16,
        16,
        16,
    )
    assert rb.verify_trajectories(out) == 1


def test_malformed_pickle_and_png(tmp_path, rlbench_modules):
    ep_dir, _ = _write_episode(tmp_path / "src", *rlbench_modules)
    pkl = ep_dir / "low_dim_obs.pkl"
    good = pkl.read_bytes()
    pkl.write_bytes(good[: len(good) // 2])
    with pytest.raises(CorruptFileError, match="not a readable RLBench pickle"):
        rb.load_demo(pkl)

    class Evil:
        def __reduce__(self):
            return (eval, ("1",))

    pkl.write_bytes(pickle.dumps(Evil()))
    with pytest.raises(CorruptFileError, match="refusing to load global builtins.eval"):
        rb.load_demo(pkl)
    pkl.write_bytes(good)
    png = ep_dir / "front_depth" / "1.png"
    png.write_bytes(png.read_bytes()[:30])
    (ep,) = rb.find_episodes(tmp_path / "src", "close_jar")
    with pytest.raises(CorruptFileError, match="PNG"):
        rb.read_step(ep, rb.load_demo(pkl)[1], 1)
    Image.fromarray(np.zeros((S, S), np.uint8)).save(png)  # greyscale: not RGB-encoded depth
    with pytest.raises(CorruptFileError, match="RGB PNG"):
        rb.read_step(ep, rb.load_demo(pkl)[1], 1)
    from dlp3d.core.data.registry import DatasetUnavailableError

    with pytest.raises(DatasetUnavailableError, match="external/rlbench"):
        rb.find_episodes(tmp_path / "src", "open_drawer")
