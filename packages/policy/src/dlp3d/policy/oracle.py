"""Oracle tokens: the task's objects read from the simulator state (the ``oracle`` policy method).

One token per task object (``M`` objects, ``F = 5 + M`` columns)::

    [x, y, z (world metres), cos(k psi), sin(k psi), one-hot object id (M)]

``psi`` is the object's yaw (rotation of its x axis about world z) and ``k`` the order of the symmetry the
scripted demonstrator sees in it (:mod:`dlp3d.policy.demos.scripted`): ``k = 4`` for the cubes (grasped
at any of four equivalent yaws, period pi/2), ``k = 1`` for the nuts (the handle breaks the square's symmetry
and the demonstrator turns each nut to a yaw defined mod 2 pi) and for the can (its grasp ignores the yaw).
Encoding ``k psi`` makes the token continuous where the demonstrated grasp is (a cube at psi and psi + pi/2 is
the same scene and gets the same token). The one-hot id tells the objects apart, as the particle tokens'
appearance features would (the denoiser has no per-token index).

Poses come from each object's free joint in ``qpos`` (pure state: identical after ``set_state`` in a replay
and after ``env.step`` live). Observations call ``sim.forward()`` first, so the proprio (computed from site
kinematics) is the one the same state gives in a replay of a recorded demonstration — training tokens
(:func:`state_episodes`, from the demos' stored states) and live tokens (:func:`state_observation`) are the
same function of the state.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import numpy as np
import torch
from tqdm.auto import tqdm

from .envs.capture import proprio, quat_xyzw_to_matrix

__all__ = [
    "ORACLE_OBJECTS",
    "oracle_objects",
    "state_tokens",
    "state_observation",
    "replay_state_tokens",
    "state_episodes",
    "token_dim",
]


def _cubes(*names: str) -> Callable:
    return lambda env: [(getattr(env, n).joints[0], 4) for n in names]


#: per task: env -> [(free-joint name, symmetry order k), ...] of the objects the task moves
ORACLE_OBJECTS: dict[str, Callable] = {
    "stack": _cubes("cubeA", "cubeB"),
    "stack_three": _cubes("cubeA", "cubeB", "cubeC"),
    # single-object NutAssemblySquare: only the nut in use stays in the scene
    "square": lambda env: [(env.nuts[env.nut_id].joints[0], 1)],
    "nut_assembly": lambda env: [(n.joints[0], 1) for n in env.nuts],
    # PickPlaceCan: the can (the bins and compartments are fixed)
    "pick_place": lambda env: [(env.objects[env.object_id].joints[0], 1)],
}


def oracle_objects(env) -> list[tuple[str, int]]:
    """``[(joint name, k), ...]`` of the env's task objects (the env must come from
    :func:`dlp3d.policy.envs.make_env` / ``make_env_from_args``, which tag it with its task)."""
    task = env.dlp3d_task.name
    if task not in ORACLE_OBJECTS:
        raise KeyError(
            f"oracle tokens: no object list for task {task!r} (have {', '.join(ORACLE_OBJECTS)}); add its "
            "objects' free joints to dlp3d.policy.oracle.ORACLE_OBJECTS"
        )
    return ORACLE_OBJECTS[task](env)


def token_dim(n_objects: int) -> int:
    """``F`` of a task with ``n_objects`` objects."""
    return 5 + n_objects


def state_tokens(env, objects: Sequence[tuple[str, int]] | None = None) -> np.ndarray:
    """Tokens ``[M, 5 + M]`` float32 of the env's current state (module docstring)."""
    objects = oracle_objects(env) if objects is None else objects
    m = len(objects)
    out = np.zeros((m, token_dim(m)), dtype=np.float64)
    for i, (joint, k) in enumerate(objects):
        q = np.asarray(env.sim.data.get_joint_qpos(joint), dtype=np.float64)  # pos (3), quat wxyz (4)
        R = quat_xyzw_to_matrix(np.r_[q[4:7], q[3]])
        psi = np.arctan2(R[1, 0], R[0, 0])
        out[i, :3] = q[:3]
        out[i, 3:5] = np.cos(k * psi), np.sin(k * psi)
        out[i, 5 + i] = 1.0
    return out.astype(np.float32)


def state_observation(env, objects: Sequence[tuple[str, int]] | None = None) -> dict[str, torch.Tensor]:
    """The policy observation of the live env: ``particles [1, M, F]``, ``proprio [1, 10]``.

    Calls ``sim.forward()`` (recomputes kinematics from the state; does not change the state) so the proprio
    equals the one of a replay of the same state."""
    env.sim.forward()
    return {
        "particles": torch.from_numpy(state_tokens(env, objects))[None],
        "proprio": torch.from_numpy(proprio(env))[None],
    }


def replay_state_tokens(env, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(tokens [T, M, F], proprio [T, 10])`` of recorded flattened simulator states ``[T, S]``."""
    objects = oracle_objects(env)
    toks, props = [], []
    for s in np.asarray(states):
        env.sim.set_state_from_flattened(s)
        obs = state_observation(env, objects)
        toks.append(obs["particles"][0].numpy())
        props.append(obs["proprio"][0].numpy())
    return np.stack(toks), np.stack(props)


def state_episodes(
    demos: str | os.PathLike, n_demos: int | None = None, progress: bool = True
) -> list[dict[str, torch.Tensor]]:
    """Token trajectories of the first ``n_demos`` demos (all by default) of a robomimic-layout HDF5 file,
    from their stored states: per demo ``particles [T, M, F]``, ``proprio [T, 10]``, ``action [T, A]``.
    No rendering (the env is built without cameras)."""
    from .demos.hdf5 import DemoFile
    from .envs import make_env_from_args
    from .frames.extract import load_model_file

    with DemoFile(demos) as df:
        names = list(df.names)
        if n_demos is not None:
            if len(names) < n_demos:
                raise ValueError(
                    f"{demos}: holds {len(names)} demos, {n_demos} wanted; record more (another data root, "
                    "or delete the file to re-collect)"
                )
            names = names[:n_demos]
        env = make_env_from_args(df.env_args, render_cameras=False)
        out = []
        try:
            for name in tqdm(names, desc="state tokens", disable=not progress, dynamic_ncols=True):
                demo = df.load(name)
                load_model_file(env, demo.model_file)
                tok, prop = replay_state_tokens(env, demo.states)
                out.append(
                    {
                        "particles": torch.from_numpy(tok),
                        "proprio": torch.from_numpy(prop),
                        "action": torch.as_tensor(np.asarray(demo.actions), dtype=torch.float32),
                    }
                )
        finally:
            env.close()
    return out
