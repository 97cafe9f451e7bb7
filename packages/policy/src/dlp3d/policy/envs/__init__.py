"""The 12 MimicGen tasks on robosuite 1.5: registry, environment creation, live RGB-D capture, proprio.

``make_env(task, seed)`` builds a task (Panda, OSC_POSE delta control, agentview + sideview RGB-D, no
eye-in-hand, ``hard_reset=False``, fast render settings); ``capture_cameras(env)`` renders both cameras
(top-down rows, metric depth, ``K``, ``T_wc``); ``proprio(env)`` is the 10-d robot state token.
Fusing a live capture into a voxel grid: :func:`dlp3d.policy.frames.fuse.frame_from_capture`.
"""

from .capture import (
    PROPRIO_DIM,
    CameraFrame,
    RenderError,
    capture_cameras,
    check_depth,
    proprio,
    proprio_from_obs,
)
from .make import CAMERAS, TaskUnavailableError, env_args, make_env, make_env_from_args, seed_env
from .tasks import BUILT_HERE, MIMICGEN_ONLY, TASKS, TaskSpec, get_task, list_tasks

__all__ = [
    "BUILT_HERE",
    "CAMERAS",
    "MIMICGEN_ONLY",
    "PROPRIO_DIM",
    "TASKS",
    "CameraFrame",
    "RenderError",
    "TaskSpec",
    "TaskUnavailableError",
    "capture_cameras",
    "check_depth",
    "env_args",
    "get_task",
    "list_tasks",
    "make_env",
    "make_env_from_args",
    "proprio",
    "proprio_from_obs",
    "seed_env",
]
