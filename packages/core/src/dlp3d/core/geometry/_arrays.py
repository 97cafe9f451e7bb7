"""Input coercion shared by the geometry functions: numpy arrays or torch tensors in, numpy out."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["as_numpy", "as_points", "as_colors", "as_labels", "as_bounds"]


def as_numpy(x: Any, name: str, dtype: Any | None = None) -> np.ndarray:
    """Converts a numpy array / torch tensor / sequence to a numpy array (no copy where possible)."""
    if x is None:
        raise ValueError(f"{name}: expected an array, got None")
    if hasattr(x, "detach") and hasattr(x, "cpu"):  # torch.Tensor, without importing torch
        x = x.detach().cpu()
        if str(x.dtype) == "torch.bfloat16":
            x = x.float()
        x = x.numpy()
    arr = np.asarray(x)
    if dtype is not None and arr.dtype != dtype:
        arr = arr.astype(dtype)
    return arr


def as_points(points: Any, name: str = "points") -> np.ndarray:
    """``[N, 3]`` float64 points (non-finite entries are kept; callers mask them)."""
    p = as_numpy(points, name)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name}: expected shape [N, 3], got {list(p.shape)}")
    if not np.issubdtype(p.dtype, np.number):
        raise ValueError(f"{name}: expected a numeric array, got dtype {p.dtype}")
    return p.astype(np.float64, copy=False)


def as_colors(colors: Any, n: int, name: str = "colors", *, keep_uint8: bool = False) -> np.ndarray:
    """``[N, 3]`` float32 colours in [0, 1]; uint8 input is divided by 255 (or returned as is with
    ``keep_uint8``)."""
    c = as_numpy(colors, name)
    if c.ndim != 2 or c.shape[1] != 3 or c.shape[0] != n:
        raise ValueError(f"{name}: expected shape [{n}, 3] (one RGB per point), got {list(c.shape)}")
    if c.dtype == np.uint8:
        if keep_uint8:
            return c
        return c.astype(np.float32) / np.float32(255.0)
    c = c.astype(np.float32, copy=False)
    if c.size and (not np.all(np.isfinite(c)) or c.min() < 0.0 or c.max() > 1.0):
        raise ValueError(
            f"{name}: float colours must be finite and in [0, 1] (got range "
            f"[{np.nanmin(c):.4g}, {np.nanmax(c):.4g}]); pass uint8 for 0..255 colours"
        )
    return c


def as_labels(labels: Any, n: int, name: str = "labels") -> np.ndarray:
    """``[N]`` int64 instance labels."""
    lab = as_numpy(labels, name)
    if lab.ndim != 1 or lab.shape[0] != n:
        raise ValueError(f"{name}: expected shape [{n}] (one label per point), got {list(lab.shape)}")
    if not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"{name}: expected integer labels, got dtype {lab.dtype}")
    return lab.astype(np.int64, copy=False)


def as_bounds(pmin: Any, pmax: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validated workspace box corners, each ``[3]`` float64 (x, y, z), with ``pmin < pmax``."""
    lo = as_numpy(pmin, "pmin", np.float64).reshape(-1)
    hi = as_numpy(pmax, "pmax", np.float64).reshape(-1)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"bounds: pmin/pmax must have 3 entries (x, y, z), got {lo.shape} and {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"bounds: pmin/pmax must be finite, got {lo.tolist()} / {hi.tolist()}")
    if np.any(hi <= lo):
        raise ValueError(f"bounds: need pmin < pmax on every axis, got pmin={lo.tolist()} pmax={hi.tolist()}")
    return lo, hi
