"""Task registry, environment creation, live RGB-D capture and proprio (robosuite 1.5, real rendering)."""

import numpy as np
import pytest

from dlp3d.policy.envs import (
    BUILT_HERE,
    MIMICGEN_ONLY,
    TASKS,
    RenderError,
    TaskUnavailableError,
    capture_cameras,
    check_depth,
    get_task,
    make_env,
    proprio,
    proprio_from_obs,
    seed_env,
)
from dlp3d.policy.envs.capture import quat_xyzw_to_matrix, rotation_6d

pytestmark = pytest.mark.slow  # expensive module fixtures (envs, demos, trained models, subprocesses)


@pytest.fixture(scope="module")
def env():
    e = make_env("stack", seed=3, render_cameras=True, image_size=64)
    yield e
    e.close()


def test_registry_names_all_twelve_tasks():
    assert len(TASKS) == 12
    assert set(BUILT_HERE) == {"stack", "stack_three", "square", "nut_assembly", "pick_place"}
    assert len(MIMICGEN_ONLY) == 7
    assert get_task("Square_D0").name == "square" and get_task("NutAssemblySquare").name == "square"
    for t in TASKS.values():
        assert np.all(np.array(t.pmax) > np.array(t.pmin))
        assert t.pmin[2] < t.table_height < t.pmax[2]  # the table surface lies inside the box
    with pytest.raises(KeyError, match="unknown task"):
        get_task("juggling")


def test_mimicgen_only_task_says_what_to_install():
    with pytest.raises(TaskUnavailableError, match=r"mimicgen.*install|install.*mimicgen"):
        make_env("coffee", seed=0)


def test_capture_shapes_flip_and_camera_matrices(env):
    cams = capture_cameras(env)
    assert list(cams) == ["agentview", "sideview"]
    for c in cams.values():
        assert c.rgb.shape == (64, 64, 3) and c.rgb.dtype == np.uint8
        assert c.depth.shape == (64, 64) and np.all(np.isfinite(c.depth)) and c.depth.min() > 0
        R = c.T_wc[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
        assert c.K[0, 0] > 0 and abs(c.K[0, 2] - 31.5) < 1.0
    # agentview looks down at the table from the front: after the flip, row 0 (top) sees farther than the
    # bottom rows (the table edge next to the camera)
    d = cams["agentview"].depth
    assert d[:8].mean() > d[-8:].mean() + 0.2


def test_nan_depth_is_an_error_not_a_frame(env, monkeypatch):
    with pytest.raises(RenderError, match="NaN/inf"):
        check_depth(np.array([[1.0, np.nan]]), "test")
    real = env.sim.render

    def broken(*a, **k):
        rgb, depth = real(*a, **k)
        depth = depth.copy()
        depth[3, 5] = np.nan
        return rgb, depth

    monkeypatch.setattr(env.sim, "render", broken)
    with pytest.raises(RenderError, match=r"camera 'agentview'.*hard_reset=False"):
        capture_cameras(env)


def test_proprio_matches_observations_and_conventions(env):
    obs = seed_env(env, 5)
    p = proprio(env)
    assert p.shape == (10,) and p.dtype == np.float32
    np.testing.assert_allclose(p[:3], obs["robot0_eef_pos"], atol=1e-5)
    # 6-D rotation = first two columns of the grip site's rotation (robot0_eef_quat_site, xyzw)
    R = quat_xyzw_to_matrix(obs["robot0_eef_quat_site"])
    np.testing.assert_allclose(p[3:9], np.r_[R[:, 0], R[:, 1]], atol=1e-4)
    np.testing.assert_allclose(
        proprio_from_obs(obs["robot0_eef_pos"], obs["robot0_eef_quat_site"], obs["robot0_gripper_qpos"]),
        p,
        atol=1e-4,
    )
    assert 0.0 <= p[9] <= 1.0
    # closing the gripper lowers the opening to ~0 (fingers stop on each other)
    for _ in range(15):
        env.step(np.r_[np.zeros(6), 1.0])
    assert proprio(env)[9] < 0.1 < p[9]
    # hand-checked 6-D rotation of a 90 degree yaw
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(rotation_6d(Rz), [0, 1, 0, -1, 0, 0])
    np.testing.assert_allclose(
        quat_xyzw_to_matrix([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]), Rz, atol=1e-12
    )


def test_seeded_reset_is_deterministic(env):
    a = seed_env(env, 11)["cubeA_pos"].copy()
    seed_env(env, 12)
    b = seed_env(env, 11)["cubeA_pos"]
    np.testing.assert_allclose(a, b)


def test_stack_three_success_rule():
    e = make_env("stack_three", seed=0, render_cameras=False)
    try:
        assert not e._check_success()
        sim = e.sim

        def place(cube, xyz):
            sim.data.set_joint_qpos(getattr(e, cube).joints[0], np.r_[xyz, 1, 0, 0, 0])

        place("cubeB", [0.0, 0.0, 0.825])
        place("cubeA", [0.0, 0.0, 0.8 + 0.05 + 0.02])
        place("cubeC", [0.0, 0.0, 0.8 + 0.05 + 0.04 + 0.02])
        sim.forward()
        for _ in range(10):
            e.step(np.r_[0, 0, 0.5, 0, 0, 0, -1.0])  # hand up and away, gripper open
        assert e._check_success()
        place("cubeC", [0.15, 0.15, 0.82])
        sim.forward()
        e.step(np.r_[np.zeros(6), -1.0])
        assert not e._check_success()
    finally:
        e.close()
