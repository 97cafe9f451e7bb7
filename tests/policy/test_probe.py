"""Token probe: hand-computed geometry, exact on the oracle's tokens, large on random tokens, the gate."""

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_EGL_DEVICE_ID", "0")  # see test_rollout.py
pytest.importorskip("robosuite")

from dlp3d.policy.probe import (  # noqa: E402
    PROBE_MAX_ERROR_M,
    ProbeConfig,
    ProbeRefusedError,
    check_probe,
    nearest_particle_error,
    run_probe,
    token_positions,
    true_object_poses,
    yaw_error_deg,
)
from dlp3d.policy.workspace import task_workspace  # noqa: E402

pytestmark = pytest.mark.slow  # expensive module fixtures (envs, demos, trained models, subprocesses)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """(demos file, oracle token trajectories [T, 2, 7] of its 3 demos, their names)."""
    from dlp3d.policy.demos import collect_demos
    from dlp3d.policy.oracle import state_episodes

    path = tmp_path_factory.mktemp("probe") / "demos.hdf5"
    collect_demos("stack", 3, path, seed=0, progress=False)
    eps = state_episodes(path, progress=False)
    return path, [e["particles"].numpy() for e in eps], ["demo_0", "demo_1", "demo_2"]


def test_positions_map_normalised_coordinates_through_the_box():
    ws = task_workspace("stack", "tight")  # x, y in [-0.15, 0.15], z in [0.79, 1.09]
    tok = np.zeros((1, 3, 12))
    tok[0, 0, :3] = (-1, -1, -1)  # the box's min corner
    tok[0, 1, :3] = (1, 1, 1)  # its max corner
    tok[0, 2, :3] = (0, 0.5, 0)  # centre in x and z, three quarters along y
    tok[0, :, 7] = (0.9, 0.2, 0.6)  # z_t
    pos, active = token_positions(tok, "3d-dlp", ws)
    np.testing.assert_allclose(pos[0], [[-0.15, -0.15, 0.79], [0.15, 0.15, 1.09], [0.0, 0.075, 0.94]])
    assert active.tolist() == [[True, False, True]]
    with pytest.raises(ValueError, match="image-plane"):
        token_positions(tok, "2d-dlp", ws)


def test_nearest_active_particle_distance_by_hand():
    pos = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 0.3, 0]], [[0.0, 0, 0], [1, 0, 0], [0, 0.3, 0]]])
    active = np.array([[True, False, True], [False, False, False]])  # frame 2: none active -> all
    true = np.array([[[0.9, 0, 0], [0, 0.4, 0]], [[0.9, 0, 0], [0, 0.4, 0]]])
    d = nearest_particle_error(pos, active, true)
    # frame 1: the particle at x = 1 is inactive, so object 1's nearest is the origin (0.9), object 2's
    # the one at y = 0.3 (0.1); frame 2 uses all three: 0.1 and 0.1
    np.testing.assert_allclose(d, [[0.9, 0.1], [0.1, 0.1]])


def test_yaw_error_respects_the_cube_symmetry():
    def cs(psi):
        return np.array([np.cos(4 * psi), np.sin(4 * psi)])

    a = np.deg2rad(10.0)
    same = yaw_error_deg(cs(a + np.pi / 2)[None], cs(a)[None], [4])  # a quarter turn: the same cube
    off = yaw_error_deg(cs(a + np.deg2rad(30))[None], cs(a)[None], [4])
    worst = yaw_error_deg(cs(a + np.deg2rad(45))[None], cs(a)[None], [4])
    np.testing.assert_allclose([same[0], off[0], worst[0]], [0.0, 30.0, 45.0], atol=1e-9)


def test_true_poses_are_the_oracle_tokens(demos):
    path, toks, names = demos
    poses, ks = true_object_poses(path, names)
    assert ks == [4, 4] and [p.shape for p in poses] == [t[..., :5].shape for t in toks]
    for p, t in zip(poses, toks, strict=True):
        np.testing.assert_allclose(p, t[..., :5], atol=1e-6)
    with pytest.raises(KeyError, match="no demos"):
        true_object_poses(path, ["demo_9"])


def test_probe_is_exact_on_oracle_tokens_and_large_on_random_ones(demos):
    path, toks, names = demos
    poses, ks = true_object_poses(path, names)
    cfg = ProbeConfig()
    rep = run_probe(toks[:2], poses[:2], toks[2:], poses[2:], ks, "oracle", None, cfg)
    assert max(rep["nearest_particle_m"]["mean"]) < 1e-6  # the tokens are the positions
    assert rep["max_position_rmse_m"] < 0.5 * PROBE_MAX_ERROR_M  # the learned read-out finds them too
    assert max(rep["yaw_error_deg"]) < 5.0 and max(rep["position_rmse_first_m"]) < 0.5 * PROBE_MAX_ERROR_M
    check_probe(rep, PROBE_MAX_ERROR_M)  # passes the gate
    # tokens that carry nothing: the read-out is no better than the mean training position
    g = np.random.default_rng(0)
    rnd = [g.normal(size=t.shape).astype(np.float32) for t in toks]
    bad = run_probe(rnd[:2], poses[:2], rnd[2:], poses[2:], ks, "oracle", None, cfg)
    assert bad["max_position_rmse_m"] > PROBE_MAX_ERROR_M
    assert max(bad["position_rmse_first_m"]) > PROBE_MAX_ERROR_M
    assert bad["max_position_rmse_m"] > 0.5 * max(bad["mean_position_rmse_m"])
    assert bad["max_position_rmse_m"] > 10 * rep["max_position_rmse_m"]
    with pytest.raises(ProbeRefusedError) as e:
        check_probe(bad, PROBE_MAX_ERROR_M, "stack/3d-dlp")
    msg = str(e.value)
    assert f"{bad['max_position_rmse_m']:.4f} m" in msg and "0.02 m threshold" in msg
    assert "--set suite.probe_max_error=" in msg
    check_probe(bad, 0.0)  # 0: measured, never refused


def test_bad_input_is_refused(demos):
    path, toks, names = demos
    poses, ks = true_object_poses(path, names)
    with pytest.raises(ValueError, match="stored states"):
        run_probe(toks[:2], poses[:2], [toks[2][:-1]], poses[2:], ks, "oracle")
    with pytest.raises(ValueError, match="held-out"):
        run_probe(toks, poses, [], [], ks, "oracle")
    with pytest.raises(ValueError, match="pass its workspace"):
        run_probe(toks[:2], poses[:2], toks[2:], poses[2:], ks, "3d-dlp")
