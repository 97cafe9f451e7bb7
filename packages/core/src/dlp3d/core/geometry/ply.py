"""PLY I/O for coloured, labelled point clouds (via ``plyfile``).

Written files have one ``vertex`` element with float32 ``x, y, z``, optional uchar ``red, green, blue`` and an
optional int32 instance-label property (default name ``label``). Binary little-endian by default; ASCII on
request. Writes are atomic. Reading a malformed or truncated file raises
:class:`dlp3d.core.io.CorruptFileError`.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from ..io import CorruptFileError, atomic_write_bytes
from .pointcloud import PointCloud

__all__ = ["write_ply", "read_ply"]


def write_ply(
    path: str | os.PathLike,
    cloud: PointCloud,
    *,
    binary: bool = True,
    label_property: str = "label",
) -> Path:
    """Writes ``cloud`` (points, optional colours and labels) to ``path`` atomically; returns the path."""
    if not isinstance(cloud, PointCloud):
        raise TypeError(f"write_ply: expected a PointCloud, got {type(cloud).__name__}")
    n = len(cloud)
    if n and not np.all(np.isfinite(cloud.points)):
        raise ValueError(f"write_ply({path}): points contain NaN/inf; crop or mask them first")
    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if cloud.colors is not None:
        dtype += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    if cloud.labels is not None:
        if n and (cloud.labels.min() < np.iinfo(np.int32).min or cloud.labels.max() > np.iinfo(np.int32).max):
            raise ValueError(f"write_ply({path}): labels do not fit int32")
        dtype += [(label_property, "<i4")]
    v = np.empty(n, dtype=dtype)
    v["x"], v["y"], v["z"] = (cloud.points[:, i].astype(np.float32) for i in range(3))
    if cloud.colors is not None:
        c = cloud.colors_uint8()
        v["red"], v["green"], v["blue"] = c[:, 0], c[:, 1], c[:, 2]
    if cloud.labels is not None:
        v[label_property] = cloud.labels.astype(np.int32)
    buf = io.BytesIO()
    PlyData([PlyElement.describe(v, "vertex")], text=not binary, byte_order="<").write(buf)
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


def read_ply(path: str | os.PathLike, *, label_property: str = "label") -> PointCloud:
    """Reads a PLY point cloud: ``vertex`` x/y/z, optional red/green/blue and ``label_property``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"PLY file not found: {path}")
    try:
        ply = PlyData.read(str(path))
        if "vertex" not in ply:
            raise CorruptFileError(path, "PLY file has no 'vertex' element")
        v = ply["vertex"].data
        names = set(v.dtype.names or ())
    except CorruptFileError:
        raise
    except Exception as e:  # plyfile raises PlyParseError, ValueError, EOFError, ... on bad files
        raise CorruptFileError(path, f"malformed or truncated PLY file ({type(e).__name__}: {e})") from e
    missing = {"x", "y", "z"} - names
    if missing:
        raise CorruptFileError(path, f"PLY vertex element lacks {sorted(missing)}")
    pts = np.stack([np.asarray(v[k], dtype=np.float64) for k in "xyz"], 1)
    colors = None
    if {"red", "green", "blue"} <= names:
        c = np.stack([np.asarray(v[k]) for k in ("red", "green", "blue")], 1)
        if c.dtype == np.uint8:
            colors = c
        elif np.issubdtype(c.dtype, np.floating):
            colors = np.clip(c.astype(np.float32), 0, 1)
        else:
            colors = np.clip(c, 0, 255).astype(np.uint8)
    labels = np.asarray(v[label_property]).astype(np.int64) if label_property in names else None
    try:
        return PointCloud(pts, colors, labels)
    except ValueError as e:
        raise CorruptFileError(path, f"invalid PLY contents ({e})") from e
