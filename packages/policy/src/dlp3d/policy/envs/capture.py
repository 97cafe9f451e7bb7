"""Live capture: per-camera RGB-D with camera matrices, and the robot's proprioception.

``capture_cameras`` renders ``agentview`` and ``sideview`` at the current simulator state, flips rows to
top-down (MuJoCo/OpenGL returns bottom-up images), converts MuJoCo's normalised depth to metric z-depth with
``robosuite.utils.camera_utils.get_real_depth_map`` and refuses non-finite depth (the symptom of a freed GL
context, see ``environment.md``) with :class:`RenderError`.

Proprio (10-d, the paper's policy token): end-effector position (3), 6-D rotation (6: the first two columns of
the rotation matrix of the end-effector quaternion, ``[R[:, 0], R[:, 1]]``) and the gripper opening
(1: finger-joint travel normalised to [0, 1], 0 closed, 1 fully open). The end effector is the gripper's
``grip_site`` — the frame of ``robot0_eef_quat_site`` in robosuite 1.5 and of ``robot0_eef_quat`` in the
robosuite-1.4 MimicGen datasets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "RenderError",
    "CameraFrame",
    "capture_cameras",
    "check_depth",
    "proprio",
    "proprio_from_obs",
    "rotation_6d",
    "quat_xyzw_to_matrix",
    "gripper_opening",
    "PROPRIO_DIM",
]

PROPRIO_DIM = 10


class RenderError(RuntimeError):
    """A rendered frame is unusable (non-finite or non-positive depth, garbage buffers)."""


@dataclass
class CameraFrame:
    """One camera's capture.

    Attributes:
        name: camera name. rgb: ``[H, W, 3]`` uint8, row 0 = top. depth: ``[H, W]`` float32 metric
            z-depth (m).
        K: ``[3, 3]`` OpenCV intrinsics (pixels). T_wc: ``[4, 4]`` camera-to-world (OpenCV axes).
    """

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_wc: np.ndarray


def check_depth(depth: np.ndarray, where: str) -> None:
    """Raises :class:`RenderError` unless every depth value is finite and positive."""
    d = np.asarray(depth)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(d) | (d <= 0)
    n_bad = int(np.count_nonzero(bad))
    if n_bad:
        fin = d[np.isfinite(d)]
        rng = f"[{fin.min():.4g}, {fin.max():.4g}]" if fin.size else "none finite"
        raise RenderError(
            f"{where}: {n_bad} of {d.size} depth pixels are NaN/inf/<= 0 (finite range {rng}). The render "
            "context is broken: create the env with hard_reset=False (dlp3d.policy.envs.make_env does) "
            "and do not let an old env's render context be garbage-collected while a new one is in use"
        )


def capture_cameras(
    env, cameras=None, image_size: int | tuple[int, int] | None = None
) -> dict[str, CameraFrame]:
    """Renders RGB-D from each camera at the simulator's current state.

    Args:
        env: an env from :func:`dlp3d.policy.envs.make_env` (``render_cameras=True``).
        cameras: camera names (default ``agentview``, ``sideview``).
        image_size: ``N`` or ``(H, W)``; default: the size the env was made with.

    Returns:
        ``{camera: CameraFrame}`` with RGB rows flipped to top-down and metric depth.

    Raises:
        RenderError: the env has no offscreen renderer, or depth is not finite and positive everywhere.
    """
    from robosuite.utils.camera_utils import (
        get_camera_extrinsic_matrix,
        get_camera_intrinsic_matrix,
        get_real_depth_map,
    )

    from .make import CAMERAS

    if env.sim._render_context_offscreen is None:
        raise RenderError(
            "capture_cameras: this env has no offscreen renderer; use make_env(render_cameras=True)"
        )
    cameras = list(cameras or CAMERAS)
    if image_size is None:
        kw = getattr(env, "dlp3d_env_kwargs", {})
        image_size = (int(kw.get("camera_heights", 128)), int(kw.get("camera_widths", 128)))
    h, w = (image_size, image_size) if isinstance(image_size, int) else image_size
    out = {}
    for cam in cameras:
        rgb, depth = env.sim.render(camera_name=cam, width=int(w), height=int(h), depth=True)
        rgb = np.ascontiguousarray(rgb[::-1])
        raw = np.asarray(depth[::-1])
        with np.errstate(invalid="ignore"):
            bad_raw = ~np.isfinite(raw) | (raw < 0) | (raw > 1)
        if bad_raw.any():  # MuJoCo's normalised depth must be in [0, 1]; garbage buffers give NaN / 1e36
            check_depth(np.where(bad_raw, np.nan, 1.0), f"camera {cam!r} (raw normalised depth)")
        depth = np.ascontiguousarray(get_real_depth_map(env.sim, raw)).astype(np.float32)
        if depth.ndim == 3:
            depth = depth[..., 0]
        check_depth(depth, f"camera {cam!r}")
        out[cam] = CameraFrame(
            name=cam,
            rgb=rgb.astype(np.uint8, copy=False),
            depth=depth,
            K=np.asarray(get_camera_intrinsic_matrix(env.sim, cam, int(h), int(w)), dtype=np.float64),
            T_wc=np.asarray(get_camera_extrinsic_matrix(env.sim, cam), dtype=np.float64),
        )
    return out


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) ``[..., 4]`` (x, y, z, w) -> rotation matrices ``[..., 3, 3]``."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternion: expected last dimension 4 (x, y, z, w), got {list(q.shape)}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(~np.isfinite(n)) or np.any(n < 1e-8):
        raise ValueError("quaternion: got a zero or non-finite quaternion")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def rotation_6d(R: np.ndarray) -> np.ndarray:
    """``[..., 3, 3]`` -> ``[..., 6]``: the first two columns, ``[R[:, 0], R[:, 1]]`` (Zhou et al. 2019)."""
    R = np.asarray(R)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], -1)


def gripper_opening(finger_qpos: np.ndarray, finger_range: np.ndarray) -> np.ndarray:
    """Finger joint positions ``[..., F]`` -> opening ``[...]`` in [0, 1] (mean travel away from closed).

    ``finger_range [F, 2]`` are the joints' limits; a finger's closed end is the limit nearest 0 (Panda:
    joint 1 in [0, 0.04] closes at 0, joint 2 in [-0.04, 0] closes at 0).
    """
    q = np.asarray(finger_qpos, dtype=np.float64)
    r = np.asarray(finger_range, dtype=np.float64)
    closed = np.where(np.abs(r[:, 0]) <= np.abs(r[:, 1]), r[:, 0], r[:, 1])
    opened = np.where(np.abs(r[:, 0]) <= np.abs(r[:, 1]), r[:, 1], r[:, 0])
    frac = (q - closed) / (opened - closed)
    return np.clip(frac.mean(-1), 0.0, 1.0)


PANDA_FINGER_RANGE = np.array([[0.0, 0.04], [-0.04, 0.0]])


def proprio_from_obs(eef_pos, eef_quat_xyzw, gripper_qpos, finger_range=PANDA_FINGER_RANGE) -> np.ndarray:
    """Proprio ``[..., 10]`` from observation arrays (``[..., 3]``, ``[..., 4]`` xyzw, ``[..., F]``)."""
    pos = np.asarray(eef_pos, dtype=np.float64)
    r6 = rotation_6d(quat_xyzw_to_matrix(eef_quat_xyzw))
    g = gripper_opening(gripper_qpos, finger_range)[..., None]
    return np.concatenate([pos, r6, g], -1).astype(np.float32)


def _finger_joints(env):
    robot = env.robots[0]
    joints = robot.gripper_joints["right"] if isinstance(robot.gripper_joints, dict) else robot.gripper_joints
    model = env.sim.model
    ids = [model.joint_name2id(j) for j in joints]
    return [model.jnt_qposadr[i] for i in ids], np.array([model.jnt_range[i] for i in ids])


def proprio(env) -> np.ndarray:
    """The 10-d proprio ``[10]`` float32 of the env's current simulator state (grip site, finger joints)."""
    robot = env.robots[0]
    sid = robot.eef_site_id["right"] if isinstance(robot.eef_site_id, dict) else robot.eef_site_id
    pos = np.array(env.sim.data.site_xpos[sid], dtype=np.float64)
    R = np.array(env.sim.data.site_xmat[sid], dtype=np.float64).reshape(3, 3)
    adr, rng = _finger_joints(env)
    g = gripper_opening(env.sim.data.qpos[adr], rng)
    return np.concatenate([pos, rotation_6d(R), [g]]).astype(np.float32)
