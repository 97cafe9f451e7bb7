"""The RLBench environment adapter (PerAct task subset), written against RLBench's real API.

RLBench runs on CoppeliaSim through PyRep; none of the three is on a package index. Everything here that
touches the simulator goes through :func:`require_rlbench`, which fails up front with what to install:

1. CoppeliaSim 4.1.0 (https://www.coppeliarobotics.com/previousVersions) unpacked somewhere, with
   ``COPPELIASIM_ROOT=<dir>``, ``LD_LIBRARY_PATH=$COPPELIASIM_ROOT`` and
   ``QT_QPA_PLATFORM_PLUGIN_PATH=$COPPELIASIM_ROOT`` exported;
2. PyRep: ``pip install git+https://github.com/stepjam/PyRep.git``;
3. RLBench: ``pip install git+https://github.com/stepjam/RLBench.git``.

Protocol (PerAct's): the 10 tasks of :data:`PERACT_TASKS`, 25 rollouts per task (per seed), success when the
task's reward reaches 0.5, observations from the ``front``, ``overhead``, ``left_shoulder`` and
``right_shoulder`` RGB-D cameras, fused (RLBench's world-frame point clouds) into a voxel grid on the fixed
workspace box :data:`SCENE_BOUNDS`. The language instruction is one of the task's descriptions (returned by
``task.reset()``), drawn once per episode and encoded once per episode.

Actions are the absolute end-effector pose plus gripper, ``[x, y, z, rot6d (6), gripper]`` (10-d, the
proprio layout): converted to RLBench's ``EndEffectorPoseViaPlanning`` / ``EndEffectorPoseViaIK`` action
``[x, y, z, qx, qy, qz, qw]`` + ``Discrete`` gripper (1 open, 0 closed).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "PERACT_TASKS",
    "RLBENCH_CAMERAS",
    "SCENE_BOUNDS",
    "RLBenchUnavailableError",
    "require_rlbench",
    "RLBenchEnv",
    "rot6d_to_quat_xyzw",
    "quat_xyzw_to_rot6d",
    "INSTALL",
    "run_rlbench_episode",
    "ROLLOUTS_PER_TASK",
    "SUCCESS_REWARD",
]

#: our task name (paper_results.csv) -> RLBench task class name
PERACT_TASKS: dict[str, str] = {
    "close_jar": "CloseJar",
    "open_drawer": "OpenDrawer",
    "sweep_to_dustpan_of_size": "SweepToDustpanOfSize",
    "meat_off_grill": "MeatOffGrill",
    "turn_tap": "TurnTap",
    "slide_block_to_color_target": "SlideBlockToColorTarget",
    "put_item_in_drawer": "PutItemInDrawer",
    "reach_and_drag": "ReachAndDrag",
    "push_buttons": "PushButtons",
    "stack_blocks": "StackBlocks",
}
RLBENCH_CAMERAS = ("front", "overhead", "left_shoulder", "right_shoulder")
#: PerAct's fixed workspace box (x, y, z), metres
SCENE_BOUNDS = ((-0.3, -0.5, 0.6), (0.7, 0.5, 1.6))
SUCCESS_REWARD = 0.5
ROLLOUTS_PER_TASK = 25

INSTALL = (
    "RLBench is not importable here. It needs (none of these is on PyPI): (1) CoppeliaSim 4.1.0 from "
    "https://www.coppeliarobotics.com/previousVersions, with COPPELIASIM_ROOT=<its dir>, "
    "LD_LIBRARY_PATH=$COPPELIASIM_ROOT and QT_QPA_PLATFORM_PLUGIN_PATH=$COPPELIASIM_ROOT exported; "
    "(2) PyRep: pip install git+https://github.com/stepjam/PyRep.git; "
    "(3) RLBench: pip install git+https://github.com/stepjam/RLBench.git"
)


class RLBenchUnavailableError(RuntimeError):
    """RLBench (or PyRep / CoppeliaSim) cannot be imported; the message says what to install."""


def require_rlbench() -> dict[str, Any]:
    """Imports RLBench's API modules or raises :class:`RLBenchUnavailableError` with :data:`INSTALL`."""
    try:
        return {
            "environment": importlib.import_module("rlbench.environment"),
            "action_mode": importlib.import_module("rlbench.action_modes.action_mode"),
            "arm": importlib.import_module("rlbench.action_modes.arm_action_modes"),
            "gripper": importlib.import_module("rlbench.action_modes.gripper_action_modes"),
            "obs_config": importlib.import_module("rlbench.observation_config"),
            "tasks": importlib.import_module("rlbench.tasks"),
        }
    except Exception as e:  # ImportError, or PyRep failing to load CoppeliaSim's shared libraries
        raise RLBenchUnavailableError(f"{INSTALL}. (import failed: {type(e).__name__}: {e})") from e


def quat_xyzw_to_rot6d(q: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[..., 4]`` (x, y, z, w) -> first two rotation-matrix columns ``[..., 6]``."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = np.moveaxis(q, -1, 0)
    c1 = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + z * w), 2 * (x * z - y * w)], -1)
    c2 = np.stack([2 * (x * y - z * w), 1 - 2 * (x * x + z * z), 2 * (y * z + x * w)], -1)
    return np.concatenate([c1, c2], -1)


def rot6d_to_quat_xyzw(r6: np.ndarray) -> np.ndarray:
    """Two columns ``[..., 6]`` (orthonormalised by Gram-Schmidt) -> unit quaternion (x, y, z, w)."""
    r6 = np.asarray(r6, dtype=np.float64)
    a, b = r6[..., :3], r6[..., 3:]
    c1 = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b - (c1 * b).sum(-1, keepdims=True) * c1
    c2 = b / np.linalg.norm(b, axis=-1, keepdims=True)
    c3 = np.cross(c1, c2)
    R = np.stack([c1, c2, c3], -1)
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat().reshape(*R.shape[:-2], 4)


@dataclass
class RLBenchFrame:
    """One fused observation: ``grid [4, N, N, N]`` RGBO, ``proprio [10]``, ``images {camera: [H, W, 3]}``."""

    grid: np.ndarray
    proprio: np.ndarray
    images: dict[str, np.ndarray]


class RLBenchEnv:
    """One RLBench task in CoppeliaSim (headless), PerAct's cameras and workspace.

    ``mode="dense"`` executes poses with ``EndEffectorPoseViaIK`` (dense trajectories, T = 5 policies);
    ``mode="keyframe"`` with ``EndEffectorPoseViaPlanning`` (keyframe policies).
    """

    def __init__(self, task: str, *, image_size: int = 128, mode: str = "dense", headless: bool = True):
        if task not in PERACT_TASKS:
            raise KeyError(f"unknown RLBench task {task!r}; the PerAct subset is {sorted(PERACT_TASKS)}")
        if mode not in ("dense", "keyframe"):
            raise ValueError(f"RLBenchEnv.mode: 'dense' or 'keyframe', got {mode!r}")
        api = require_rlbench()
        oc = api["obs_config"].ObservationConfig()
        oc.set_all(False)
        for cam in RLBENCH_CAMERAS:
            cc = getattr(oc, f"{cam}_camera")
            cc.rgb = True
            cc.depth = True
            cc.point_cloud = True
            cc.image_size = (image_size, image_size)
        oc.gripper_pose = True
        oc.gripper_open = True
        arm_cls = (
            api["arm"].EndEffectorPoseViaIK if mode == "dense" else api["arm"].EndEffectorPoseViaPlanning
        )
        action_mode = api["action_mode"].MoveArmThenGripper(
            arm_action_mode=arm_cls(), gripper_action_mode=api["gripper"].Discrete()
        )
        self.env = api["environment"].Environment(action_mode=action_mode, obs_config=oc, headless=headless)
        self.env.launch()
        self.task = self.env.get_task(getattr(api["tasks"], PERACT_TASKS[task]))
        self.name = task
        self.descriptions: list[str] = []
        self._obs = None
        self.success = False

    def reset(self, seed: int) -> list[str]:
        """Seeds RLBench's variation/placement RNG, resets; returns the task descriptions (paraphrases)."""
        np.random.seed(int(seed))  # RLBench samples variations and object poses with numpy's global RNG
        self.task.sample_variation()
        self.descriptions, self._obs = self.task.reset()
        self.success = False
        return list(self.descriptions)

    def capture_frame(self, resolution: int) -> RLBenchFrame:
        """Fuses the four cameras' world-frame point clouds into an RGBO grid on :data:`SCENE_BOUNDS`."""
        from dlp3d.core.geometry import PointCloud, crop_to_box, voxelize

        o = self._obs
        pts = np.concatenate([getattr(o, f"{c}_point_cloud").reshape(-1, 3) for c in RLBENCH_CAMERAS])
        rgb = np.concatenate([getattr(o, f"{c}_rgb").reshape(-1, 3) for c in RLBENCH_CAMERAS]) / 255.0
        lo, hi = np.asarray(SCENE_BOUNDS[0]), np.asarray(SCENE_BOUNDS[1])
        crop = crop_to_box(PointCloud(pts, rgb.astype(np.float32)), lo, hi)
        grid = voxelize(crop.cloud, pmin=lo, pmax=hi, resolution=int(resolution), mode="rgbo").grid
        pose = np.asarray(o.gripper_pose, dtype=np.float64)  # [x, y, z, qx, qy, qz, qw]
        prop = np.concatenate([pose[:3], quat_xyzw_to_rot6d(pose[3:7]), [float(o.gripper_open)]])
        return RLBenchFrame(
            grid, prop.astype(np.float32), {c: getattr(o, f"{c}_rgb") for c in RLBENCH_CAMERAS}
        )

    def step(self, action10: np.ndarray) -> float:
        """Executes ``[x, y, z, rot6d (6), gripper]``; returns the reward (success when >= 0.5)."""
        a = np.asarray(action10, dtype=np.float64)
        if a.shape != (10,):
            raise ValueError(f"RLBenchEnv.step: expected a 10-d absolute pose action, got shape {a.shape}")
        rl_action = np.concatenate([a[:3], rot6d_to_quat_xyzw(a[3:9]), [1.0 if a[9] > 0.5 else 0.0]])
        self._obs, reward, terminate = self.task.step(rl_action)
        self.success = self.success or reward >= SUCCESS_REWARD
        return float(reward)

    def close(self) -> None:
        self.env.shutdown()


def run_rlbench_episode(
    env: RLBenchEnv, agent, seed: int, max_steps: int, language=None, rng: np.random.Generator | None = None
) -> dict[str, Any]:
    """One closed-loop RLBench episode: reset with ``seed``, draw one instruction paraphrase and encode it
    once (``language``: a :class:`dlp3d.policy.language.LanguageCache`), then plan / execute / replan until
    reward >= 0.5 or ``max_steps`` actions."""
    import torch

    from .language import sample_paraphrase

    descriptions = env.reset(seed)
    instruction = None
    if language is not None:
        instruction = sample_paraphrase(descriptions, rng or np.random.default_rng(seed))
        states, mask = language.get([instruction])
        agent.lang = (states, mask)
    g = torch.Generator().manual_seed(int(seed))
    steps = plans = 0
    while steps < max_steps and not env.success:
        obs, _ = agent.observe(env)
        actions, _ = agent.act(obs, g)
        plans += 1
        for a in actions[: agent.n_exe]:
            env.step(a)
            steps += 1
            if env.success or steps >= max_steps:
                break
    return {"success": bool(env.success), "steps": steps, "plans": plans, "instruction": instruction}
