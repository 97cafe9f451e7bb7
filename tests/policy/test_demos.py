"""Scripted demos: success on seeded episodes, robomimic HDF5 layout round trip, replay, bad files."""

import json

import h5py
import numpy as np
import pytest

from dlp3d.core.io import CorruptFileError
from dlp3d.policy.demos import collect_demos, open_demos, run_episode
from dlp3d.policy.envs import make_env, make_env_from_args, proprio

pytestmark = pytest.mark.slow  # expensive module fixtures (envs, demos, trained models, subprocesses)


@pytest.fixture(scope="module")
def stack_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "stack.hdf5"
    summary = collect_demos("stack", 2, path, seed=7, progress=False)
    return path, summary


def test_scripted_stack_succeeds_on_seeded_episodes(stack_file):
    _, summary = stack_file
    assert summary["demos"] == 2 and summary["attempts"] == 2  # both seeded episodes succeeded


@pytest.mark.parametrize(
    "task, seed",
    [
        ("pick_place", 1000),
        # seed 1001: the short turn would end with the hand half turned over the square peg; the demonstrator
        # then stalled on the way back (elbow on its limit) and never placed the round nut
        ("nut_assembly", 1001),
    ],
)
def test_scripted_episode_succeeds(task, seed):
    env = make_env(task, seed=0, render_cameras=False)
    try:
        res = run_episode(env, task, seed, record=False)
    finally:
        env.close()
    assert res.success, f"{task} seed {seed} failed after {res.steps} steps"


def test_hdf5_has_robomimic_layout(stack_file):
    path, _ = stack_file
    with h5py.File(path, "r") as h:
        data = h["data"]
        args = json.loads(data.attrs["env_args"])
        assert args["env_name"] == "Stack" and args["type"] == 1 and "env_kwargs" in args
        assert args["env_kwargs"]["robots"] == "Panda" and args["env_kwargs"]["hard_reset"] is False
        assert sorted(data.keys()) == ["demo_0", "demo_1"]
        total = 0
        for name in data:
            g = data[name]
            T = g.attrs["num_samples"]
            total += T
            assert g["actions"].shape == (T, 7) and np.abs(g["actions"][()]).max() <= 1.0
            assert g["states"].shape[0] == T and g["rewards"].shape == (T,) and g["dones"].shape == (T,)
            assert g["dones"][-1] == 1 and g["dones"][:-1].sum() == 0
            assert g["rewards"][-1] > 0  # the last steps are after the success
            assert "<mujoco" in g.attrs["model_file"]
            for k in ("robot0_eef_pos", "robot0_gripper_qpos", "cubeA_pos"):
                assert g["obs"][k].shape[0] == T
        assert data.attrs["total"] == total
        assert [n.decode() for n in h["mask/train"][()]] == ["demo_0", "demo_1"]


def test_reader_round_trip(stack_file):
    path, _ = stack_file
    with open_demos(path) as f, h5py.File(path, "r") as h:
        assert f.names == ["demo_0", "demo_1"] and f.mask("train") == ["demo_0", "demo_1"]
        d = f.load("demo_1")
        np.testing.assert_array_equal(d.actions, h["data/demo_1/actions"][()])
        np.testing.assert_array_equal(d.states, h["data/demo_1/states"][()])
        np.testing.assert_array_equal(d.obs["cubeA_pos"], h["data/demo_1/obs/cubeA_pos"][()])
        assert d.attrs["seed"] == 8 and len(d) == h["data/demo_1"].attrs["num_samples"]
        with pytest.raises(KeyError, match="mask/valid"):
            f.mask("valid")


def test_replaying_states_reproduces_recorded_observations(stack_file):
    path, _ = stack_file
    with open_demos(path) as f:
        d = f.load("demo_0")
        env = make_env_from_args(f.env_args, render_cameras=False)
    try:
        # robosuite reads positions after mj_step, whose kinematics lag qpos by one 2 ms physics substep;
        # after set_state + forward they are exact: both agree to one substep of motion (< 1 mm)
        for t in (0, len(d) // 2, len(d) - 1):
            env.sim.set_state_from_flattened(d.states[t])
            env.sim.forward()
            np.testing.assert_allclose(proprio(env)[:3], d.obs["robot0_eef_pos"][t], atol=1e-3)
            cube = env.sim.data.body_xpos[env.cubeA_body_id]
            np.testing.assert_allclose(cube, d.obs["cubeA_pos"][t], atol=1e-3)
        env.sim.set_state_from_flattened(d.states[3])
        np.testing.assert_array_equal(env.sim.get_state().flatten(), d.states[3])  # exact state round trip
    finally:
        env.close()


def test_truncated_or_malformed_hdf5_gives_clear_errors(stack_file, tmp_path):
    path, _ = stack_file
    raw = path.read_bytes()
    bad = tmp_path / "truncated.hdf5"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CorruptFileError, match="truncated.hdf5.*truncated or corrupt"):
        open_demos(bad).load("demo_0")
    nodata = tmp_path / "nodata.hdf5"
    with h5py.File(nodata, "w") as h:
        h.create_group("something")
    with pytest.raises(CorruptFileError, match="no 'data' group"):
        open_demos(nodata)
    nostates = tmp_path / "nostates.hdf5"
    with h5py.File(nostates, "w") as h:
        g = h.create_group("data")
        g.attrs["env_args"] = json.dumps({"env_name": "Stack"})
        g.create_group("demo_0").create_dataset("actions", data=np.zeros((3, 7)))
    with open_demos(nostates) as f, pytest.raises(CorruptFileError, match="demo_0 has no 'states'"):
        f.load("demo_0")
    with pytest.raises(FileNotFoundError, match="dlp3d-eval data demos"):
        open_demos(tmp_path / "missing.hdf5")
