"""Recording scripted demonstrations into robomimic HDF5, and measuring the demonstrators' success rate.

With ``noise > 0`` the executed actions carry Gaussian noise while the recorded ``actions`` are the
demonstrator's clean ones (DART-style collection: the demonstrations visit the states a slightly imperfect
policy reaches and label them with the correction).

Episode ``i`` of a run with seed ``s`` starts from the initial state of episode seed ``s + i`` (see
:func:`dlp3d.policy.envs.seed_env`); only successful episodes are kept as demonstrations (MimicGen keeps only
successful generated episodes too), and the attempts are recorded in the file's attributes.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..envs import env_args, make_env, seed_env
from .hdf5 import Demo, write_demos
from .scripted import make_scripted_policy

__all__ = ["EpisodeResult", "MAX_STEPS", "run_episode", "collect_demos", "measure_success"]

MAX_STEPS = {"stack": 300, "stack_three": 600, "square": 400, "nut_assembly": 800, "pick_place": 400}
SETTLE_STEPS = 5  # steps recorded after the first success (the final frames show the finished task)


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    steps: int
    seconds: float
    demo: Demo | None = None


def run_episode(env, task: str, seed: int, *, record: bool, noise: float = 0.0, max_steps: int | None = None):
    """Runs one scripted episode from episode seed ``seed``; returns an :class:`EpisodeResult`."""
    t0 = time.perf_counter()
    obs = seed_env(env, seed)
    pol = make_scripted_policy(task, env, seed=seed, noise=noise)
    pol.reset(env)
    max_steps = int(max_steps or MAX_STEPS[task])
    states, actions, rewards, obs_log = [], [], [], []
    success, extra = False, 0
    n_steps = 0
    for _step in range(max_steps):
        n_steps += 1
        a = pol.act(env)  # the demonstrator's (clean) action: the label
        if record:
            states.append(np.array(env.sim.get_state().flatten()))
            obs_log.append({k: np.array(v) for k, v in obs.items()})
            actions.append(a)
        obs, r, _, _ = env.step(pol.perturb(a))  # executed: with noise > 0, perturbed (DART)
        if record:
            rewards.append(float(r))
        if success:
            extra += 1
            if extra >= SETTLE_STEPS:
                break
        elif env._check_success():
            success = True
    steps = n_steps
    demo = None
    if record and success:
        T = len(actions)
        dones = np.zeros(T, dtype=np.int64)
        dones[-1] = 1
        demo = Demo(
            name="",
            actions=np.asarray(actions, dtype=np.float64),
            states=np.asarray(states),
            rewards=np.asarray(rewards),
            dones=dones,
            obs={k: np.stack([o[k] for o in obs_log]) for k in obs_log[0]},
            model_file=env.sim.model.get_xml(),
            attrs={"seed": int(seed)},
        )
    return EpisodeResult(int(seed), bool(success), int(steps), time.perf_counter() - t0, demo)


def collect_demos(
    task: str,
    n: int,
    out: str | os.PathLike,
    *,
    seed: int = 0,
    noise: float = 0.0,
    max_attempts: int | None = None,
    valid_fraction: float = 0.2,
    progress: bool = True,
) -> dict:
    """Records ``n`` successful scripted demonstrations of ``task`` into the robomimic HDF5 file ``out``.

    Args:
        task: a task with a scripted demonstrator (stack, stack_three, square, nut_assembly, pick_place).
        n: successful demonstrations to keep. seed: episode ``i`` uses episode seed ``seed + i``.
        noise: std of Gaussian noise on the executed arm actions (0: the deterministic demonstrator); the
            recorded actions are the clean ones (DART).
        max_attempts: give up after this many episodes (default ``2 n``).
        valid_fraction: last ``round(valid_fraction * n)`` demos are ``mask/valid``, the rest ``mask/train``.

    Returns:
        summary dict: path, demos, attempts, success_rate, seconds_per_episode, steps_mean.
    """
    if n < 1:
        raise ValueError(f"n: need at least one demonstration, got {n}")
    env = make_env(task, seed=seed, render_cameras=False)
    max_attempts = int(max_attempts or 2 * n)
    demos: list[Demo] = []
    results: list[EpisodeResult] = []
    bar = tqdm(total=n, desc=f"demos {task}", disable=not progress, unit="demo")
    i = 0
    while len(demos) < n and i < max_attempts:
        res = run_episode(env, task, seed + i, record=True, noise=noise)
        results.append(res)
        if res.success:
            res.demo.name = f"demo_{len(demos)}"
            demos.append(res.demo)
            bar.update(1)
        bar.set_postfix(success=f"{sum(r.success for r in results)}/{len(results)}")
        i += 1
    bar.close()
    env.close()
    if len(demos) < n:
        raise RuntimeError(
            f"{task}: only {len(demos)} of {n} demos succeeded in {max_attempts} attempts; raise max_attempts"
        )
    n_valid = int(round(valid_fraction * n))
    names = [d.name for d in demos]
    masks = {"train": names[: n - n_valid], "valid": names[n - n_valid :]} if n_valid else {"train": names}
    rate = sum(r.success for r in results) / len(results)
    summary = {
        "task": task,
        "demos": len(demos),
        "attempts": len(results),
        "success_rate": rate,
        "seconds_per_episode": float(np.mean([r.seconds for r in results])),
        "steps_mean": float(np.mean([len(d) for d in demos])),
        "seed": int(seed),
        "noise": float(noise),
        "labels": "clean demonstrator actions (noise only on the executed ones)",
        "source": "dlp3d scripted demonstrator",
    }
    env_a = env_args(env)
    write_demos(out, demos, env_a, masks=masks, attrs={"dlp3d_summary": summary})
    summary["path"] = str(Path(out))
    return summary


def measure_success(task: str, n: int, seed: int = 0, progress: bool = True, on_episode=None) -> dict:
    """Success rate of the scripted demonstrator over ``n`` seeded episodes (no cameras, nothing recorded).

    ``on_episode(summary_so_far)`` is called after every episode (e.g. to save partial results).
    """
    env = make_env(task, seed=seed, render_cameras=False)
    results = []
    bar = tqdm(range(n), desc=f"measure {task}", disable=not progress)
    for i in bar:
        results.append(run_episode(env, task, seed + i, record=False))
        bar.set_postfix(success=f"{sum(r.success for r in results)}/{len(results)}")
        if on_episode is not None:
            on_episode(_summary(task, results))
    env.close()
    return _summary(task, results)


def _summary(task: str, results: list[EpisodeResult]) -> dict:
    n = len(results)
    return {
        "task": task,
        "episodes": n,
        "seeds": [r.seed for r in results],
        "successes": int(sum(r.success for r in results)),
        "success_rate": float(np.mean([r.success for r in results])),
        "seconds_per_episode": float(np.mean([r.seconds for r in results])),
        "steps_mean": float(np.mean([r.steps for r in results])),
        "failed_seeds": [r.seed for r in results if not r.success],
    }
