"""World <-> normalised coordinates and voxel centres (docs/ARCHITECTURE.md convention).

Normalised coordinates are in [-1, 1] with ``align_corners=False`` semantics: voxel ``i`` of ``N`` along an
axis has its centre at ``(2 i + 1) / N - 1``. Positions are ordered (x, y, z); x indexes W, y indexes H, z
indexes D.
For a workspace box ``[pmin, pmax]``: ``p_n = 2 (p - pmin) / (pmax - pmin) - 1``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ._arrays import as_bounds, as_numpy

__all__ = [
    "grid_shape",
    "voxel_size",
    "world_to_normalized",
    "normalized_to_world",
    "index_to_normalized",
    "voxel_centers",
]


def grid_shape(resolution: int | tuple[int, int, int] | list[int]) -> tuple[int, int, int]:
    """``(D, H, W)`` from an int ``N`` (cubic grid) or a ``(D, H, W)`` triple."""
    if isinstance(resolution, (int, np.integer)):
        r = (int(resolution),) * 3
    else:
        r = tuple(int(v) for v in resolution)
    if len(r) != 3 or min(r) < 1:
        raise ValueError(f"resolution: expected a positive int or (D, H, W), got {resolution!r}")
    return r  # type: ignore[return-value]


def voxel_size(pmin: Any, pmax: Any, resolution: int | tuple[int, int, int]) -> np.ndarray:
    """Voxel edge lengths ``[3]`` in (x, y, z) order: ``(pmax - pmin) / (W, H, D)``."""
    lo, hi = as_bounds(pmin, pmax)
    D, H, W = grid_shape(resolution)
    return (hi - lo) / np.array([W, H, D], dtype=np.float64)


def world_to_normalized(p: Any, pmin: Any, pmax: Any) -> np.ndarray:
    """World points ``[..., 3]`` (x, y, z) -> normalised ``[..., 3]``; the box maps to [-1, 1]."""
    lo, hi = as_bounds(pmin, pmax)
    return 2.0 * (as_numpy(p, "p", np.float64) - lo) / (hi - lo) - 1.0


def normalized_to_world(p_n: Any, pmin: Any, pmax: Any) -> np.ndarray:
    """Normalised ``[..., 3]`` (x, y, z) -> world ``[..., 3]`` (inverse of :func:`world_to_normalized`)."""
    lo, hi = as_bounds(pmin, pmax)
    return lo + (as_numpy(p_n, "p_n", np.float64) + 1.0) * 0.5 * (hi - lo)


def index_to_normalized(idx_dhw: Any, resolution: int | tuple[int, int, int]) -> np.ndarray:
    """Voxel indices ``[..., 3]`` in (d, h, w) order -> normalised centres ``[..., 3]`` in (x, y, z) order."""
    D, H, W = grid_shape(resolution)
    i = as_numpy(idx_dhw, "idx_dhw", np.float64)
    if i.shape[-1] != 3:
        raise ValueError(f"idx_dhw: expected last dimension 3 (d, h, w), got {list(i.shape)}")
    n = np.array([W, H, D], dtype=np.float64)
    return (2.0 * i[..., ::-1] + 1.0) / n - 1.0


def voxel_centers(pmin: Any, pmax: Any, resolution: int | tuple[int, int, int]) -> np.ndarray:
    """World centres of every voxel, ``[D, H, W, 3]`` (x, y, z)."""
    D, H, W = grid_shape(resolution)
    d, h, w = np.meshgrid(np.arange(D), np.arange(H), np.arange(W), indexing="ij")
    idx = np.stack([d, h, w], -1)
    return normalized_to_world(index_to_normalized(idx, (D, H, W)), pmin, pmax)
