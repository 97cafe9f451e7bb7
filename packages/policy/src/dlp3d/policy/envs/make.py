"""Creating a task's environment: robosuite 1.5, Panda, OSC_POSE delta control, two static RGB-D cameras.

Facts this relies on (``environment.md``): ``hard_reset=False`` (robosuite's hard reset frees the new render
context's GL buffers: depth comes back NaN), render-speed settings (``vis.quality.offsamples = 0``,
``shadowsize = 1024``, reflections off: ~14 ms per RGB-D frame instead of 50-60 ms), and the OSC_POSE delta
controller from ``load_composite_controller_config(robot="Panda")``: action = 7 numbers in [-1, 1], 0.05 m per
unit of position, 0.5 rad per unit of axis-angle (base frame), gripper -1 open / +1 close.

Cameras are rendered on demand by :func:`dlp3d.policy.envs.capture.capture_cameras`, not inside ``env.step``
(robosuite's camera observables would render every step: 120-200 ms instead of 6-10 ms).
"""

from __future__ import annotations

import importlib
import json
import os
from typing import Any

import numpy as np

from .tasks import TaskSpec, get_task

__all__ = [
    "CAMERAS",
    "TaskUnavailableError",
    "make_env",
    "make_env_from_args",
    "env_args",
    "seed_env",
    "apply_render_settings",
    "controller_config",
]

CAMERAS = ("agentview", "sideview")
MIMICGEN_INSTALL = (
    "install MimicGen (https://github.com/NVlabs/mimicgen; `pip install -e .` from a clone, robosuite-1.5 "
    "compatible branch) so that `import mimicgen` registers its <Task>_D0 environments with robosuite"
)


class TaskUnavailableError(RuntimeError):
    """The task's environment is not importable here; the message says what to install."""


def _import_robosuite():
    os.environ.setdefault("MUJOCO_GL", "egl")
    # robosuite's EGL context parses CUDA_VISIBLE_DEVICES as the EGL device list and crashes on an empty value
    # (the usual way to hide GPUs from torch); pick EGL device 0 then, unless the user chose one.
    if os.environ.get("CUDA_VISIBLE_DEVICES", None) == "" and "MUJOCO_EGL_DEVICE_ID" not in os.environ:
        os.environ["MUJOCO_EGL_DEVICE_ID"] = "0"
    import robosuite

    from . import pick_place, stack_three  # noqa: F401  (register StackThree, PickPlaceCanTwoView)

    return robosuite


def _require_mimicgen(task: TaskSpec) -> None:
    try:
        importlib.import_module("mimicgen")
    except Exception as e:  # ImportError, or mimicgen's robosuite-1.4 imports failing on 1.5
        raise TaskUnavailableError(
            f"task {task.name!r} ({task.mimicgen_name}) exists only in the `mimicgen` package, which is not "
            f"importable here ({type(e).__name__}: {e}); {MIMICGEN_INSTALL}"
        ) from e


def controller_config() -> dict:
    """robosuite 1.5's default Panda composite controller (arm: OSC_POSE, delta input, base frame)."""
    _import_robosuite()
    from robosuite.controllers import load_composite_controller_config

    return load_composite_controller_config(robot="Panda")


def apply_render_settings(env) -> None:
    """Fast offscreen rendering: no multisampling, 1024 shadow map, no reflections (rebuilds GL buffers)."""
    import mujoco

    env.sim.model.vis.quality.offsamples = 0
    env.sim.model.vis.quality.shadowsize = 1024
    ctx = env.sim._render_context_offscreen
    if ctx is None:
        return
    ctx.gl_ctx.make_current()
    ctx.con.free()
    ctx._set_mujoco_context_and_buffers()
    ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0


def seed_env(env, seed: int):
    """Re-seeds robosuite's RNG (robot init noise) and every object placement sampler, then resets.

    Returns the reset observation. Episode ``seed`` therefore always gives the same initial state.
    """
    rng = np.random.default_rng(int(seed))
    env.rng = rng
    stack = [getattr(env, "placement_initializer", None)]
    while stack:
        s = stack.pop()
        if s is None:
            continue
        s.rng = rng
        stack.extend(getattr(s, "samplers", {}).values())
    return env.reset()


def _kwargs(
    task: TaskSpec, render_cameras: bool, image_size: int | tuple[int, int], horizon: int | None
) -> dict:
    h, w = (image_size, image_size) if isinstance(image_size, int) else image_size
    kw: dict[str, Any] = dict(
        robots="Panda",
        controller_configs=controller_config(),
        has_renderer=False,
        has_offscreen_renderer=bool(render_cameras),
        use_camera_obs=False,
        use_object_obs=True,
        reward_shaping=False,
        control_freq=20,
        hard_reset=False,
        ignore_done=True,
        horizon=int(horizon or task.horizon),
        camera_names=list(CAMERAS),
        camera_heights=int(h),
        camera_widths=int(w),
        camera_depths=True,
    )
    kw.update(dict(task.env_kwargs))
    return kw


def make_env(
    task: str,
    seed: int = 0,
    render_cameras: bool = True,
    image_size: int | tuple[int, int] = 128,
    horizon: int | None = None,
):
    """Builds ``task`` (our name or MimicGen's) on robosuite 1.5 and resets it with episode seed ``seed``.

    Args:
        task: ``stack``, ``square``, ... (see :data:`dlp3d.policy.envs.tasks.TASKS`).
        seed: episode seed (robosuite RNG and placement samplers); see :func:`seed_env`.
        render_cameras: create the offscreen renderer for ``agentview`` + ``sideview`` RGB-D.
        image_size: camera image size, ``N`` or ``(H, W)``; recorded for :func:`capture_cameras`.
        horizon: maximum steps (default: the task's rollout horizon); the env never terminates by itself
            (``ignore_done=True``): callers stop at success or at the horizon.

    Raises:
        TaskUnavailableError: a MimicGen-only task without the ``mimicgen`` package.
    """
    spec = get_task(task)
    robosuite = _import_robosuite()
    if spec.source == "mimicgen":
        _require_mimicgen(spec)
    kw = _kwargs(spec, render_cameras, image_size, horizon)
    env = robosuite.make(spec.env_name, seed=int(seed), **kw)
    return _finish(env, spec, spec.env_name, kw, seed)


def _finish(env, spec: TaskSpec, env_name: str, kw: dict, seed: int):
    env.dlp3d_task = spec
    env.dlp3d_env_name = env_name
    env.dlp3d_env_kwargs = kw
    if kw.get("has_offscreen_renderer"):
        apply_render_settings(env)
    seed_env(env, seed)
    return env


def env_args(env) -> dict:
    """robomimic's ``env_args`` (the ``data`` group attribute of a dataset): name, version, type, kwargs."""
    import robosuite

    kw = {k: v for k, v in env.dlp3d_env_kwargs.items()}
    return {
        "env_name": env.dlp3d_env_name,
        "env_version": robosuite.__version__,
        "type": 1,  # robomimic EnvType.ROBOSUITE_TYPE
        "env_kwargs": json.loads(json.dumps(kw, default=_jsonable)),
    }


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def make_env_from_args(
    args: dict,
    seed: int = 0,
    render_cameras: bool = True,
    image_size: int | tuple[int, int] | None = None,
):
    """Builds the environment an HDF5 file's ``env_args`` describes (ours or an official MimicGen file).

    The controller, cameras and rendering flags are ours (robosuite 1.5 OSC_POSE, agentview + sideview,
    ``hard_reset=False``); the task comes from ``env_name`` and its non-rendering task kwargs are kept.
    """
    name = args.get("env_name")
    if not name:
        raise ValueError("env_args: missing 'env_name'")
    spec = get_task(name)
    robosuite = _import_robosuite()
    if spec.source == "mimicgen" or name.endswith("_D0") or name.endswith("_D1") or name.endswith("_D2"):
        if name not in robosuite.environments.base.REGISTERED_ENVS:
            _require_mimicgen(spec)
    file_kw = dict(args.get("env_kwargs", {}))
    if image_size is None:
        image_size = (
            int(
                file_kw.get("camera_heights", 128)
                if not isinstance(file_kw.get("camera_heights"), list)
                else file_kw["camera_heights"][0]
            ),
            int(
                file_kw.get("camera_widths", 128)
                if not isinstance(file_kw.get("camera_widths"), list)
                else file_kw["camera_widths"][0]
            ),
        )
    kw = _kwargs(spec, render_cameras, image_size, None)
    keep = (
        "table_full_size",
        "table_friction",
        "table_offset",
        "single_object_mode",
        "object_type",
        "nut_type",
        "z_offset",
        "z_rotation",
        "bin1_pos",
        "bin2_pos",
        "lite_physics",
    )
    for k in keep:
        if k in file_kw:
            kw[k] = file_kw[k]
    env = robosuite.make(name, seed=int(seed), **kw)
    return _finish(env, spec, name, kw, seed)
