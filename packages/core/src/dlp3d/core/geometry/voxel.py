"""AABB cropping and voxelisation of point clouds into ``[C, D, H, W]`` grids, and the inverse for viewing.

Convention (docs/ARCHITECTURE.md): D<->z, H<->y, W<->x. For a box ``[pmin, pmax]`` and grid ``(D, H, W)`` the
voxel size is ``(pmax - pmin) / (W, H, D)`` (x, y, z order) and a point's index is
``floor((p - pmin) / size)``. Points outside the half-open box ``pmin <= p < pmax`` (the point exactly on
``pmax`` is outside) and non-finite points are dropped and counted, never clamped onto the faces.

Grids: ``occ`` ``[1, D, H, W]`` in {0, 1}; ``rgb`` ``[3, D, H, W]`` mean colour of the points in each voxel
(0 where empty); ``rgbo`` ``[4, D, H, W]`` = rgb + the explicit occupancy channel. Occupancy is always kept
separately (:attr:`VoxelGrid.occupancy`), never inferred from colour.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from ._arrays import as_bounds, as_colors, as_labels, as_numpy, as_points
from .coords import grid_shape, index_to_normalized, normalized_to_world
from .pointcloud import PointCloud

__all__ = ["CropResult", "VoxelGrid", "crop_to_box", "voxelize", "grid_to_points", "majority_vote"]

Mode = Literal["occ", "rgb", "rgbo"]
_CHANNELS = {"occ": 1, "rgb": 3, "rgbo": 4}


@dataclass
class CropResult:
    """Output of :func:`crop_to_box`: the kept points and what was dropped."""

    cloud: PointCloud
    n_points: int  # input points
    n_nonfinite: int  # dropped: NaN/inf coordinate
    n_outside: int  # dropped: finite but outside [pmin, pmax)


def _inside_mask(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, int, int]:
    finite = np.isfinite(p).all(1)
    with np.errstate(invalid="ignore"):
        inside = finite & (p >= lo).all(1) & (p < hi).all(1)
    n_nonfinite = int(p.shape[0] - np.count_nonzero(finite))
    n_outside = int(np.count_nonzero(finite) - np.count_nonzero(inside))
    return inside, n_nonfinite, n_outside


def _linear_index(
    p: np.ndarray, lo: np.ndarray, hi: np.ndarray, shape: tuple[int, int, int]
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Linear voxel index ``(d * H + h) * W + w`` of every point, ``D * H * W`` (a dump bin) for dropped ones.

    Works axis by axis on contiguous ``[N]`` columns (NaN fails both comparisons). Returns
    ``(inside [N] bool, lin [N] int64, n_nonfinite, n_outside)``.
    """
    D, H, W = shape
    N = p.shape[0]
    pt = np.ascontiguousarray(p.T)  # [3, N]
    inside = np.ones(N, dtype=bool)
    lin = np.zeros(N, dtype=np.int64)
    # preallocated buffers: fresh multi-MB temporaries cost a page fault per page on every call
    flag = np.empty(N, dtype=bool)
    q = np.empty(N, dtype=np.float64)
    idx = np.empty(N, dtype=np.int64)
    with np.errstate(invalid="ignore", over="ignore"):
        for axis, (n, stride) in enumerate(((W, 1), (H, W), (D, W * H))):
            x = pt[axis]
            np.greater_equal(x, lo[axis], out=flag)
            inside &= flag
            np.less(x, hi[axis], out=flag)
            inside &= flag
            np.subtract(x, lo[axis], out=q)
            q *= n / (hi[axis] - lo[axis])
            # q >= 0 for kept points, so truncation is floor; rounding can give n for a point just below pmax:
            # it is inside the box, so it goes in the last voxel
            np.copyto(idx, q, casting="unsafe")
            np.minimum(idx, n - 1, out=idx)
            if stride != 1:
                idx *= stride
            lin += idx
    n_in = int(np.count_nonzero(inside))
    lin[~inside] = D * H * W
    n_rejected = p.shape[0] - n_in
    n_nonfinite = int(np.count_nonzero(~np.isfinite(pt[:, ~inside]).all(0))) if n_rejected else 0
    return inside, lin, n_nonfinite, n_rejected - n_nonfinite


def crop_to_box(cloud: PointCloud | Any, pmin: Any, pmax: Any) -> CropResult:
    """Keeps the points inside the half-open box ``[pmin, pmax)``; drops (and counts) the rest."""
    if not isinstance(cloud, PointCloud):
        cloud = PointCloud(cloud)
    lo, hi = as_bounds(pmin, pmax)
    inside, n_nonfinite, n_outside = _inside_mask(cloud.points, lo, hi)
    return CropResult(cloud.select(inside), len(cloud), n_nonfinite, n_outside)


@dataclass
class VoxelGrid:
    """A voxelised cloud and its statistics.

    Attributes:
        grid: ``[C, D, H, W]`` float32 (C = 1 occ, 3 rgb, 4 rgbo).
        occupancy: ``[D, H, W]`` bool, voxels holding at least one point.
        counts: ``[D, H, W]`` int32, points per voxel.
        labels: ``[D, H, W]`` int64 per-voxel instance label (majority vote; -1 empty), or None.
        pmin, pmax: ``[3]`` box corners (x, y, z). mode: "occ" | "rgb" | "rgbo".
        n_points: input points. n_nonfinite / n_outside: dropped points. n_occupied: occupied voxels.
    """

    grid: np.ndarray
    occupancy: np.ndarray
    counts: np.ndarray
    labels: np.ndarray | None
    pmin: np.ndarray
    pmax: np.ndarray
    mode: str
    n_points: int
    n_nonfinite: int
    n_outside: int
    n_occupied: int

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(D, H, W)``."""
        return tuple(self.occupancy.shape)  # type: ignore[return-value]

    @property
    def voxel_size(self) -> np.ndarray:
        """Voxel edge lengths ``[3]`` (x, y, z)."""
        D, H, W = self.shape
        return (self.pmax - self.pmin) / np.array([W, H, D], dtype=np.float64)

    def stats(self) -> dict[str, int]:
        return {
            "n_points": self.n_points,
            "n_nonfinite": self.n_nonfinite,
            "n_outside": self.n_outside,
            "n_occupied": self.n_occupied,
        }

    def occupied_indices(self) -> np.ndarray:
        """``[N, 3]`` int64 (d, h, w) indices of the occupied voxels, in C (row-major) order."""
        return np.argwhere(self.occupancy)

    def to_torch(self, device: Any = None):
        """``grid`` as a float32 torch tensor ``[C, D, H, W]``."""
        import torch

        return torch.from_numpy(np.ascontiguousarray(self.grid)).to(device)


def majority_vote(voxel_ids: np.ndarray, labels: np.ndarray, n_voxels: int) -> np.ndarray:
    """Per-voxel most frequent label, vectorised. Ties go to the smallest label; empty voxels get -1.

    Args:
        voxel_ids: ``[N]`` int64 linear voxel index of each point. labels: ``[N]`` int64.
        n_voxels: total voxels. Returns ``[n_voxels]`` int64.
    """
    out = np.full(n_voxels, -1, dtype=np.int64)
    if voxel_ids.size == 0:
        return out
    lmin = int(labels.min())
    span = int(labels.max()) - lmin + 1
    keys = voxel_ids.astype(np.int64) * span + (labels - lmin)
    ukeys, cnt = np.unique(keys, return_counts=True)
    uvox, ulab = np.divmod(ukeys, span)
    order = np.lexsort((ulab, -cnt, uvox))  # by voxel, then count (desc), then label (asc)
    uvox, ulab = uvox[order], ulab[order]
    first = np.ones(uvox.size, dtype=bool)
    first[1:] = uvox[1:] != uvox[:-1]
    out[uvox[first]] = ulab[first] + lmin
    return out


def voxelize(
    points: PointCloud | Any,
    colors: Any | None = None,
    labels: Any | None = None,
    *,
    pmin: Any,
    pmax: Any,
    resolution: int | tuple[int, int, int],
    mode: Mode = "rgbo",
) -> VoxelGrid:
    """Voxelises points into a ``[C, D, H, W]`` grid on the box ``[pmin, pmax)``.

    Args:
        points: ``[N, 3]`` (x, y, z) array/tensor, or a :class:`PointCloud` (then its colours/labels are used
            unless ``colors``/``labels`` are given).
        colors: ``[N, 3]`` uint8 or float in [0, 1]; required for "rgb"/"rgbo".
        labels: optional ``[N]`` integer instance labels -> :attr:`VoxelGrid.labels` by majority vote.
        pmin, pmax: box corners (x, y, z). resolution: N or (D, H, W). mode: "occ", "rgb" or "rgbo".
    """
    if mode not in _CHANNELS:
        raise ValueError(f"mode: expected one of {sorted(_CHANNELS)}, got {mode!r}")
    if isinstance(points, PointCloud):
        colors = points.colors if colors is None else colors
        labels = points.labels if labels is None else labels
        points = points.points
    p = as_points(points)
    n = p.shape[0]
    lo, hi = as_bounds(pmin, pmax)
    D, H, W = grid_shape(resolution)
    c = None
    if mode != "occ":
        if colors is None:
            raise ValueError(f"colors: mode {mode!r} needs per-point colours [N, 3]; use mode='occ' without")
        c = as_colors(colors, n, keep_uint8=True)
    lab = as_labels(labels, n) if labels is not None else None

    inside, lin, n_nonfinite, n_outside = _linear_index(p, lo, hi, (D, H, W))
    nvox = D * H * W
    counts = np.bincount(lin, minlength=nvox + 1)[:nvox]  # bin nvox collects the dropped points
    occ = counts > 0
    grid = np.zeros((_CHANNELS[mode], nvox), dtype=np.float32)
    if c is not None:
        ct = np.ascontiguousarray(c.T, dtype=np.float64)  # [3, N]
        denom = np.maximum(counts, 1) * (255.0 if c.dtype == np.uint8 else 1.0)
        for ch in range(3):  # 3 channels, each a vectorised bincount over all points
            grid[ch] = np.bincount(lin, weights=ct[ch], minlength=nvox + 1)[:nvox] / denom
    if mode in ("occ", "rgbo"):
        grid[-1] = occ
    vlabels = None
    if lab is not None:
        vlabels = majority_vote(lin[inside], lab[inside], nvox).reshape(D, H, W)
    return VoxelGrid(
        grid=grid.reshape(-1, D, H, W),
        occupancy=occ.reshape(D, H, W),
        counts=counts.astype(np.int32).reshape(D, H, W),
        labels=vlabels,
        pmin=lo,
        pmax=hi,
        mode=mode,
        n_points=n,
        n_nonfinite=n_nonfinite,
        n_outside=n_outside,
        n_occupied=int(np.count_nonzero(occ)),
    )


def grid_to_points(
    grid: VoxelGrid | Any,
    pmin: Any | None = None,
    pmax: Any | None = None,
    *,
    occupancy: Any | None = None,
    labels: Any | None = None,
    threshold: float = 0.5,
) -> PointCloud:
    """Inverse of :func:`voxelize` for viewing: one coloured point at the centre of each occupied voxel.

    Args:
        grid: a :class:`VoxelGrid`, or a ``[C, D, H, W]`` array/tensor with C = 1 (occupancy / probability),
            3 (RGB; then ``occupancy`` is required — occupancy is never inferred from colour) or 4 (RGBO).
        pmin, pmax: box corners (taken from the VoxelGrid if omitted).
        occupancy: optional ``[D, H, W]`` (or ``[1, D, H, W]``) occupancy/probability overriding the grid's.
        labels: optional ``[D, H, W]`` per-voxel labels carried to the points.
        threshold: a voxel is occupied where occupancy > threshold.

    Returns:
        :class:`PointCloud` with points ``[N, 3]`` in (d, h, w) row-major order, colours for RGB grids.
    """
    if isinstance(grid, VoxelGrid):
        pmin = grid.pmin if pmin is None else pmin
        pmax = grid.pmax if pmax is None else pmax
        if occupancy is None:
            occupancy = grid.occupancy
        if labels is None:
            labels = grid.labels
        g = grid.grid
    else:
        g = as_numpy(grid, "grid", np.float32)
    if pmin is None or pmax is None:
        raise ValueError("grid_to_points: pmin and pmax are required for a raw grid")
    if g.ndim != 4 or g.shape[0] not in (1, 3, 4):
        raise ValueError(f"grid: expected shape [C, D, H, W] with C in (1, 3, 4), got {list(g.shape)}")
    C = g.shape[0]
    if occupancy is not None:
        o = as_numpy(occupancy, "occupancy", np.float32)
        if o.ndim == 4 and o.shape[0] == 1:
            o = o[0]
        if o.shape != g.shape[1:]:
            raise ValueError(f"occupancy: expected shape {list(g.shape[1:])}, got {list(o.shape)}")
    elif C in (1, 4):
        o = g[-1]
    else:
        raise ValueError("grid_to_points: an RGB grid [3, D, H, W] needs an explicit occupancy array")
    idx = np.argwhere(o > threshold)
    pts = normalized_to_world(index_to_normalized(idx, g.shape[1:]), pmin, pmax)
    colors = None
    if C >= 3:
        colors = np.clip(g[:3, idx[:, 0], idx[:, 1], idx[:, 2]].T, 0.0, 1.0)
    lab = None
    if labels is not None:
        lab_g = as_numpy(labels, "labels", np.int64)
        if lab_g.shape != g.shape[1:]:
            raise ValueError(f"labels: expected shape {list(g.shape[1:])}, got {list(lab_g.shape)}")
        lab = lab_g[idx[:, 0], idx[:, 1], idx[:, 2]]
    return PointCloud(pts, colors, lab)
