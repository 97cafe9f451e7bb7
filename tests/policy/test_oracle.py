"""Oracle (simulator-state) tokens: the same function of the state in a replay of recorded states and live,
the token layout, and DART collection recording the clean actions."""

import numpy as np
import pytest

pytest.importorskip("robosuite")

from dlp3d.policy.demos import collect  # noqa: E402
from dlp3d.policy.demos.scripted import ScriptedPolicy, make_scripted_policy  # noqa: E402
from dlp3d.policy.envs import make_env, seed_env  # noqa: E402
from dlp3d.policy.oracle import replay_state_tokens, state_observation, state_tokens  # noqa: E402


@pytest.fixture(scope="module")
def stack_env():
    env = make_env("stack", seed=0, render_cameras=False)
    yield env
    env.close()


def test_replayed_states_give_the_live_tokens(stack_env):
    """Tokens and proprio observed live while the scripted demonstrator acts equal (bitwise) those of a
    replay of the states recorded at the same steps, in another env."""
    env = stack_env
    seed_env(env, 3)
    pol = make_scripted_policy("stack", env, seed=3)
    pol.reset(env)
    states, live_tok, live_prop = [], [], []
    for _ in range(25):
        states.append(np.array(env.sim.get_state().flatten()))  # as collect.run_episode records it
        obs = state_observation(env)
        live_tok.append(obs["particles"][0].numpy())
        live_prop.append(obs["proprio"][0].numpy())
        env.step(pol.act(env))
    other = make_env("stack", seed=99, render_cameras=False)
    try:
        tok, prop = replay_state_tokens(other, np.stack(states))
    finally:
        other.close()
    assert np.array_equal(tok, np.stack(live_tok)) and np.array_equal(prop, np.stack(live_prop))
    assert not np.array_equal(tok[0], tok[-1])  # the hand moved the scene / the tokens follow the state


def test_token_layout_and_cube_symmetry(stack_env):
    env = stack_env
    seed_env(env, 5)
    tok = state_tokens(env)
    assert tok.shape == (2, 7) and tok.dtype == np.float32
    assert np.array_equal(tok[:, 5:], np.eye(2, dtype=np.float32))  # one-hot object ids
    assert np.allclose(np.hypot(tok[:, 3], tok[:, 4]), 1.0, atol=1e-6)
    joint = env.cubeA.joints[0]
    q = np.array(env.sim.data.get_joint_qpos(joint))
    assert np.allclose(tok[0, :3], q[:3], atol=1e-6)
    # a quarter turn of cube A about z is the same scene for the demonstrator: the same token (k = 4)
    w, x, y, z = q[3:]
    c = s = np.sqrt(0.5)  # quaternion of +90 degrees about z, composed on the left
    q2 = q.copy()
    q2[3:] = [c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w]
    env.sim.data.set_joint_qpos(joint, q2)
    env.sim.forward()
    assert np.allclose(state_tokens(env), tok, atol=1e-5)


@pytest.mark.parametrize(
    "task, n", [("stack_three", 3), ("square", 1), ("nut_assembly", 2), ("pick_place", 1)]
)
@pytest.mark.slow
def test_every_scripted_task_has_oracle_objects(task, n):
    env = make_env(task, seed=0, render_cameras=False)
    try:
        assert state_tokens(env).shape == (n, 5 + n)
    finally:
        env.close()


@pytest.mark.slow
def test_dart_collection_records_the_clean_actions(monkeypatch, stack_env):
    """With noise > 0 the env executes perturbed actions but the demo's labels are the demonstrator's own."""
    clean, executed = [], []
    act, perturb = ScriptedPolicy.act, ScriptedPolicy.perturb

    def logged_act(self, env):
        a = act(self, env)
        clean.append(np.array(a))
        return a

    def logged_perturb(self, a):
        out = perturb(self, a)
        executed.append(np.array(out))
        return out

    monkeypatch.setattr(ScriptedPolicy, "act", logged_act)
    monkeypatch.setattr(ScriptedPolicy, "perturb", logged_perturb)
    res = collect.run_episode(stack_env, "stack", 4, record=True, noise=0.2)
    assert res.success and res.demo is not None
    labels = res.demo.actions
    assert np.array_equal(labels, np.stack(clean)[: len(labels)])
    diff = np.abs(np.stack(executed)[: len(labels)] - labels)
    assert diff[:, :6].max() > 0.05 and np.all(diff[:, 6] == 0)  # arm noise only; the gripper is clean
    # noise 0: perturb is the identity
    pol = make_scripted_policy("stack", stack_env, seed=1)
    a = np.linspace(-1, 1, 7)
    assert pol.perturb(a) is a
