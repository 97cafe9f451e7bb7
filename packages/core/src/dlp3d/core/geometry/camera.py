"""Pinhole cameras: back-projection of RGB-D images to world points, projection, and multi-view fusion.

Conventions (docs/ARCHITECTURE.md): intrinsics ``K [3, 3]`` in pixels (OpenCV: the centre of pixel
``(u, v)`` — column ``u``, row ``v``, row 0 at the top — is at integer coordinates), extrinsics
``T_wc [4, 4]`` camera-to-world with OpenCV camera axes (x right, y down, z forward). Depth is metric z-depth
(distance along the camera's optical axis, not along the ray); NaN, ±inf and values <= 0 are invalid
and dropped.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._arrays import as_numpy
from .pointcloud import PointCloud, concatenate

__all__ = [
    "BackprojectResult",
    "valid_depth_mask",
    "backproject",
    "fuse_views",
    "project",
    "intrinsics_from_fovy",
    "check_camera",
]


@dataclass
class BackprojectResult:
    """Output of :func:`backproject`.

    Attributes:
        cloud: world-frame points of the valid pixels (row-major pixel order).
        valid: ``[H, W]`` bool, pixels with finite, positive depth.
        n_pixels: H * W.
        n_invalid: pixels dropped for NaN/inf/<= 0 depth.
    """

    cloud: PointCloud
    valid: np.ndarray
    n_pixels: int
    n_invalid: int


def check_camera(K: Any, T_wc: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validates and returns ``K [3, 3]`` and ``T_wc [4, 4]`` as float64."""
    K = as_numpy(K, "K", np.float64)
    T = as_numpy(T_wc, "T_wc", np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K: expected shape [3, 3], got {list(K.shape)}")
    if T.shape != (4, 4):
        raise ValueError(f"T_wc: expected shape [4, 4], got {list(T.shape)}")
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(T))):
        raise ValueError("K/T_wc: camera matrices must be finite")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError("T_wc: expected a rigid transform (orthonormal rotation, last row [0, 0, 0, 1])")
    return K, T


def valid_depth_mask(depth: Any) -> np.ndarray:
    """``[H, W]`` bool: finite and strictly positive depth."""
    d = as_numpy(depth, "depth")
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > 0)


def backproject(
    depth: Any,
    K: Any,
    T_wc: Any,
    rgb: Any | None = None,
    labels: Any | None = None,
) -> BackprojectResult:
    """Back-projects one RGB-D view to world-frame points.

    Args:
        depth: ``[H, W]`` metric z-depth (``[1, H, W]`` accepted).
        K: ``[3, 3]`` intrinsics (pixels). T_wc: ``[4, 4]`` camera-to-world (OpenCV axes).
        rgb: optional ``[H, W, 3]`` (uint8 or float in [0, 1]) or ``[3, H, W]`` float colours.
        labels: optional ``[H, W]`` integer per-pixel instance labels.

    Returns:
        :class:`BackprojectResult` with the valid pixels' points ``[N, 3]`` (and colours/labels).
    """
    d = as_numpy(depth, "depth")
    if d.ndim == 3 and d.shape[0] == 1:
        d = d[0]
    if d.ndim != 2:
        raise ValueError(f"depth: expected shape [H, W], got {list(d.shape)}")
    H, W = d.shape
    K, T = check_camera(K, T_wc)
    valid = valid_depth_mask(d)
    vv, uu = np.nonzero(valid)
    z = d[vv, uu].astype(np.float64)
    # the normalised ray first, then times z: (u - cx) * z could overflow for huge (but finite) depths
    x = (uu - K[0, 2] - K[0, 1] * (vv - K[1, 2]) / K[1, 1]) / K[0, 0] * z
    y = (vv - K[1, 2]) / K[1, 1] * z
    pc = np.stack([x, y, z], 1)
    pw = pc @ T[:3, :3].T + T[:3, 3]
    colors = None
    if rgb is not None:
        c = as_numpy(rgb, "rgb")
        if c.shape != (H, W, 3) and c.shape == (3, H, W):
            c = np.moveaxis(c, 0, -1)  # channels-first [3, H, W]
        if c.shape != (H, W, 3):
            raise ValueError(f"rgb: expected shape [{H}, {W}, 3] or [3, {H}, {W}], got {list(c.shape)}")
        colors = c[vv, uu]
    lab = None
    if labels is not None:
        lab_img = as_numpy(labels, "labels")
        if lab_img.shape != (H, W):
            raise ValueError(f"labels: expected shape [{H}, {W}], got {list(lab_img.shape)}")
        lab = lab_img[vv, uu]
    n_invalid = int(H * W - vv.size)
    return BackprojectResult(PointCloud(pw, colors, lab), valid, H * W, n_invalid)


def fuse_views(
    depths: list[Any],
    Ks: list[Any],
    T_wcs: list[Any],
    rgbs: list[Any] | None = None,
    labels: list[Any] | None = None,
) -> tuple[PointCloud, int]:
    """Back-projects several views into one world-frame cloud.

    Args are per-view lists (or arrays with a leading ``V`` axis) as in :func:`backproject`.

    Returns:
        ``(cloud, n_invalid)``: the concatenated cloud (view 0's points first) and the total invalid pixels.
    """
    V = len(depths)
    if len(Ks) != V or len(T_wcs) != V:
        raise ValueError(f"fuse_views: got {V} depths but {len(Ks)} K and {len(T_wcs)} T_wc")
    if rgbs is not None and len(rgbs) != V:
        raise ValueError(f"fuse_views: got {V} depths but {len(rgbs)} rgb images")
    if labels is not None and len(labels) != V:
        raise ValueError(f"fuse_views: got {V} depths but {len(labels)} label images")
    results = [
        backproject(
            depths[i],
            Ks[i],
            T_wcs[i],
            None if rgbs is None else rgbs[i],
            None if labels is None else labels[i],
        )
        for i in range(V)
    ]
    return concatenate([r.cloud for r in results]), sum(r.n_invalid for r in results)


def project(points: Any, K: Any, T_wc: Any) -> tuple[np.ndarray, np.ndarray]:
    """Projects world points ``[N, 3]``: returns pixel coordinates ``[N, 2]`` (u, v) and z-depth ``[N]``."""
    K, T = check_camera(K, T_wc)
    p = as_numpy(points, "points", np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points: expected shape [N, 3], got {list(p.shape)}")
    R, t = T[:3, :3], T[:3, 3]
    pc = (p - t) @ R  # world -> camera: R^T (p - t)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = pc @ K.T
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, z


def intrinsics_from_fovy(fovy_deg: float, height: int, width: int) -> np.ndarray:
    """OpenCV ``K`` of an ideal pinhole with vertical field of view ``fovy_deg`` (square pixels, e.g. MuJoCo).

    The principal point is the image centre, ``((W - 1) / 2, (H - 1) / 2)`` in the integer-pixel-centre
    convention.
    """
    if not (0 < fovy_deg < 180):
        raise ValueError(f"fovy_deg: expected a field of view in (0, 180) degrees, got {fovy_deg}")
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
