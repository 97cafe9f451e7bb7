"""Real closed-loop rollouts in robosuite with the full live pipeline (tiny smoke-preset models)."""

import os

import numpy as np
import pytest
import torch

# tests/conftest.py sets CUDA_VISIBLE_DEVICES="" (CPU torch); robosuite's EGL context then parses ""
# as a device id and fails. An explicit EGL device takes precedence there.
os.environ.setdefault("MUJOCO_EGL_DEVICE_ID", "0")
pytest.importorskip("robosuite")

from dlp3d.core.models.registry import get_model_entry  # noqa: E402
from dlp3d.core.presets import get_run_config  # noqa: E402
from dlp3d.core.train.config import DatasetInfo  # noqa: E402
from dlp3d.policy.ec_diffuser import ECDiffuserPolicy, get_policy_preset  # noqa: E402
from dlp3d.policy.rollout import (  # noqa: E402
    ParticleAgent,
    RolloutConfig,
    RolloutRecorder,
    VoxelAgent,
    evaluate_seeds,
    run_episode,
)
from dlp3d.policy.tokens_dataset import Representation, particle_tokens, tokens_to_particles  # noqa: E402


@pytest.fixture(scope="module")
def env():
    from dlp3d.policy.envs import make_env

    e = make_env("stack", seed=0, image_size=64)
    yield e
    e.close()


def _rep_2d(method):
    cfg = get_run_config("2d-dlp", "2d-generic-shapes", "smoke")
    s = cfg.model.image_size
    model = get_model_entry("2d-dlp").build(cfg.model, DatasetInfo("live", "rgbd", 3, (s, s)))
    torch.manual_seed(0)
    return Representation(method, model, image_size=s)


def _policy_for(obs, horizon=4, exe=2, with_bg=True):
    """A smoke policy for ``obs``'s token widths; ``with_bg=False``: no background stream (``bg_dim = 0``,
    what the protocol sets when ``z_bg`` is constant)."""
    mcfg, _ = get_policy_preset("smoke", "stack")
    bg_dim = obs["bg"].shape[-1] if with_bg else 0
    mcfg = mcfg.replace(
        particle_dim=obs["particles"].shape[-1], bg_dim=bg_dim, horizon=horizon, n_exe_steps=exe
    )
    pol = ECDiffuserPolicy(mcfg)
    g = torch.Generator().manual_seed(0)
    t = 10
    ep = {
        "particles": obs["particles"][0].expand(t, -1, -1)
        + 0.1 * torch.randn(t, *obs["particles"].shape[1:], generator=g),
        "proprio": obs["proprio"].expand(t, -1) + 0.01,
        "action": 0.3 * torch.randn(t, 7, generator=g),
    }
    if with_bg:
        ep["bg"] = obs["bg"].expand(t, -1)
    pol.normalizer.fit([ep])
    pol.update_ema(0.0)
    return pol.eval()


@pytest.mark.slow
@pytest.mark.parametrize(("method", "with_bg"), [("2d-dlp", True), ("2d-dlp-mv", True), ("2d-dlp", False)])
def test_live_rollout_2d(env, method, with_bg, tmp_path):
    rep = _rep_2d(method)
    agent = ParticleAgent(rep, ECDiffuserPolicy(get_policy_preset("smoke")[0]))
    obs, ctx = agent.observe(env)
    m = rep.model.cfg.n_particles * (2 if method == "2d-dlp-mv" else 1)
    assert obs["particles"].shape[:2] == (1, m) and obs["proprio"].shape == (1, 10)
    if method == "2d-dlp-mv":
        assert torch.all(obs["particles"][0, :, -2:].sum(-1) == 1)  # camera one-hot
    # without a background stream the plans carry no z_bg: the recorder decodes them with the observed one
    agent = ParticleAgent(rep, _policy_for(obs, with_bg=with_bg))
    rec = RolloutRecorder(tmp_path / "r.rrd")
    q0 = env.sim.data.qpos.copy()
    out = run_episode(env, agent, seed=42 * 10_000, max_steps=5, recorder=rec)
    rec.close()
    assert out["steps"] == 5 and out["plans"] == 3 and not out["success"]
    assert not np.allclose(env.sim.data.qpos, q0)  # the robot moved under the policy's actions
    assert (tmp_path / "r.rrd").stat().st_size > 1000


def test_token_roundtrip_voxel_layout():
    from dlp3d.core.particles import Particles

    b, m = 2, 5
    p = Particles(
        z_p=torch.rand(b, m, 3) * 2 - 1,
        z_s=torch.randn(b, m, 3),
        z_t=torch.rand(b, m),
        z_f=torch.randn(b, m, 4),
        z_bg=torch.randn(b, 4),
    )
    tok = particle_tokens(p)
    assert tok.shape == (b, m, 12) and torch.all(tok[..., 6] == 0)
    q = tokens_to_particles(tok, p.z_bg, 3)
    for k in ("z_p", "z_s", "z_t", "z_f"):
        assert torch.allclose(getattr(q, k), getattr(p, k))


def test_live_rollout_equidiff_and_seeded_protocol(env):
    from dlp3d.baselines.equidiff import EquiDiffPolicy, VoxelWindows, get_equidiff_preset

    mcfg, _ = get_equidiff_preset("smoke", 4, 2)
    pol = EquiDiffPolicy(mcfg.replace(horizon=4, n_exe_steps=2, diffusion_steps=3))
    action, proprio = torch.randn(20, 7) * 0.3, torch.randn(20, 10)
    voxels = torch.zeros(20, 3, 16, 16, 16, dtype=torch.uint8)
    pol.fit_normalizer(VoxelWindows([{"voxels": voxels, "proprio": proprio, "action": action}], horizon=4))
    pol.update_ema(0.0)
    agent = VoxelAgent(pol, resolution=16)
    obs, ctx = agent.observe(env)
    assert obs["voxels"].shape == (1, 3, 16, 16, 16) and ctx["grid"][3].sum() > 50  # the table and cubes
    # the recorder sees the cameras the grid was fused from (recordings and PNG strips of voxel methods)
    assert set(ctx["images"]) == {"agentview", "sideview"}
    assert all(im.ndim == 3 and im.shape[-1] == 3 for im in ctx["images"].values())
    cfg = RolloutConfig(seeds=[42, 123], n_rollouts=1, max_steps=2)
    res = evaluate_seeds(env, agent, cfg, progress=False)
    assert [r.seed for r in res] == [42, 123] and all(r.steps == [2] for r in res)
    assert all(r.rate_pct == 0.0 for r in res)
    # progress beside success: Stack's staged rewards, episode maxima, named by the task
    from dlp3d.eval.protocols.policy import stage_progress

    for r in res:
        sm = r.episodes[0]["stage_max"]
        assert len(sm) == 3 and 0.0 < sm[0] <= 0.5 and sm[1] == 0.0 and sm[2] == 0.0  # 2 steps: no lift
        prog = stage_progress("stack", r.episodes)
        assert set(prog) == {"stage_reach_grasp", "stage_lift_align", "stage_stack"}
        assert prog["stage_reach_grasp"] == [sm[0]]
    assert stage_progress("stack", [{"stage_max": [0.1, 0.0]}]) == {}  # names do not match: nothing
    assert stage_progress("coffee", [{"stage_max": None}]) == {}
