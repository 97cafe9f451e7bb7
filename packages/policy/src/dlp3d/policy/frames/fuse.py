"""Live frames: capture both cameras, back-project, fuse, crop to the task box and voxelise (RGBO).

This is the per-step perception of a rollout as well as the per-frame work of the extraction: one function,
:func:`frame_from_env`, used by both. Geometry comes from :mod:`dlp3d.core.geometry` (``fuse_views``,
``crop_to_box``, ``voxelize``); nothing is re-implemented here.

Instance labels come from MuJoCo's segmentation render: every geom is mapped to its root body; bodies of the
task's objects get labels ``1..K`` (in the env's object order), the robot gets ``K + 1``, everything else
(table, floor, walls, bins, pegs) is ``0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dlp3d.core.geometry import PointCloud, VoxelGrid, crop_to_box, fuse_views, voxelize

from ..envs.capture import CameraFrame, capture_cameras, proprio

__all__ = [
    "LiveFrame",
    "frame_from_env",
    "fuse_capture",
    "instance_labels",
    "segment_cameras",
    "geom_instance_map",
]


@dataclass
class LiveFrame:
    """One fused, voxelised observation.

    Attributes:
        cameras: ``{name: CameraFrame}`` (RGB top-down uint8, metric depth, K, T_wc).
        labels: ``{name: [H, W] int64}`` per-pixel instance labels (see module docstring), or None.
        cloud: the fused world-frame cloud cropped to the box (colours, labels if given).
        grids: ``{resolution: VoxelGrid}`` RGBO grids ``[4, N, N, N]`` on the task box, with per-voxel labels.
        proprio: ``[10]`` float32 (eef position, 6-D rotation, gripper opening).
        n_points / n_outside: fused valid points and those outside the box.
    """

    cameras: dict[str, CameraFrame]
    labels: dict[str, np.ndarray] | None
    cloud: PointCloud
    grids: dict[int, VoxelGrid]
    proprio: np.ndarray
    n_points: int
    n_outside: int


def geom_instance_map(env) -> np.ndarray:
    """``[ngeom]`` int64: instance label of every MuJoCo geom (0 background, 1..K objects, K + 1 robot)."""
    m = env.sim.model
    root_of_geom = np.asarray(m.geom_bodyid)
    root_of_geom = np.asarray(m.body_rootid)[root_of_geom]
    label_of_root = np.zeros(m.nbody, dtype=np.int64)
    objects = list(getattr(env.model, "mujoco_objects", []) or [])
    for k, obj in enumerate(objects, start=1):
        label_of_root[m.body_rootid[m.body_name2id(obj.root_body)]] = k
    robot_root = m.body_rootid[m.body_name2id(env.robots[0].robot_model.root_body)]
    label_of_root[robot_root] = len(objects) + 1
    return label_of_root[root_of_geom]


def segment_cameras(env, cameras, image_size, geom_map: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-pixel instance labels ``{camera: [H, W] int64}`` (rows top-down) from MuJoCo segmentation."""
    import mujoco

    h, w = (image_size, image_size) if isinstance(image_size, int) else image_size
    gm = geom_instance_map(env) if geom_map is None else geom_map
    out = {}
    for cam in cameras:
        seg = env.sim.render(camera_name=cam, width=int(w), height=int(h), segmentation=True)[::-1]
        objtype, objid = seg[..., 0], seg[..., 1]
        lab = np.zeros((int(h), int(w)), dtype=np.int64)
        is_geom = (objtype == int(mujoco.mjtObj.mjOBJ_GEOM)) & (objid >= 0) & (objid < gm.shape[0])
        lab[is_geom] = gm[objid[is_geom]]
        out[cam] = lab
    return out


def instance_labels(env, cameras, image_size) -> dict[str, np.ndarray]:
    return segment_cameras(env, cameras, image_size)


def fuse_capture(
    cams: dict[str, CameraFrame],
    pmin,
    pmax,
    resolutions=(64,),
    labels: dict[str, np.ndarray] | None = None,
) -> tuple[PointCloud, dict[int, VoxelGrid], int, int]:
    """Fuses captured views into one cloud, crops it to ``[pmin, pmax)``, voxelises it (RGBO) per resolution.

    Returns:
        ``(cropped_cloud, {resolution: VoxelGrid}, n_points, n_outside)``.
    """
    names = list(cams)
    cloud, _ = fuse_views(
        [cams[n].depth for n in names],
        [cams[n].K for n in names],
        [cams[n].T_wc for n in names],
        [cams[n].rgb for n in names],
        None if labels is None else [labels[n] for n in names],
    )
    if len(cloud) == 0:
        raise ValueError("fuse_capture: the cameras produced no valid depth pixels")
    crop = crop_to_box(cloud, pmin, pmax)
    if len(crop.cloud) == 0:
        raise ValueError(
            f"fuse_capture: none of the {len(cloud)} fused points lies in the workspace box "
            f"pmin={list(np.round(pmin, 3))}, pmax={list(np.round(pmax, 3))}: wrong box or camera matrices"
        )
    grids = {
        int(r): voxelize(crop.cloud, pmin=pmin, pmax=pmax, resolution=int(r), mode="rgbo")
        for r in resolutions
    }
    return crop.cloud, grids, len(cloud), crop.n_outside


def frame_from_env(
    env,
    resolutions=(64,),
    cameras=None,
    image_size=None,
    with_labels: bool = True,
    pmin=None,
    pmax=None,
) -> LiveFrame:
    """Captures the env's current state and returns the fused, voxelised :class:`LiveFrame`.

    Args:
        env: an env from :func:`dlp3d.policy.envs.make_env` with ``render_cameras=True``.
        resolutions: voxel grid resolutions (cubic), e.g. ``(64, 32)``.
        cameras, image_size: default: ``agentview`` + ``sideview`` at the env's image size.
        with_labels: also render segmentation for per-pixel and per-voxel instance labels.
        pmin, pmax: workspace box (default: the task's box).

    Raises:
        dlp3d.policy.envs.RenderError: non-finite depth from any camera.
    """
    spec = env.dlp3d_task
    pmin = np.asarray(spec.pmin if pmin is None else pmin, dtype=np.float64)
    pmax = np.asarray(spec.pmax if pmax is None else pmax, dtype=np.float64)
    cams = capture_cameras(env, cameras, image_size)
    size = next(iter(cams.values())).depth.shape
    labels = None
    if with_labels:
        gm = getattr(env, "_dlp3d_geom_map", None)
        if gm is None or gm.shape[0] != env.sim.model.ngeom:
            gm = geom_instance_map(env)
            env._dlp3d_geom_map = gm
        labels = segment_cameras(env, list(cams), size, gm)
    cloud, grids, n_points, n_outside = fuse_capture(cams, pmin, pmax, resolutions, labels)
    return LiveFrame(cams, labels, cloud, grids, proprio(env), n_points, n_outside)
