"""Trilinear 3D spatial transformers: glimpse extraction and compact-support patch placement.

Conventions (ARCHITECTURE.md): volumes ``[B, C, D, H, W]``, positions (x, y, z) in [-1, 1] with
``align_corners=False`` voxel centres. A particle at position ``p`` with scale ``s`` (per axis, the box
side as a
fraction of the grid side, i.e. the box's half-extent in normalised units) covers the box ``p ± s``; its
canonical patch coordinate ``u ∈ [-1, 1]³`` maps to ``p + s · u``.

* :func:`extract_glimpses` samples every particle's ``g³`` glimpse directly from the shared volume with ONE
  ``grid_sample`` over a ``[B, K·g, g, g, 3]`` grid — the volume is never repeated per particle.
* :func:`place_windows` places decoded patches back with zero padding (compact support): each particle is
  evaluated only on the voxels of its own axis-aligned window (side ``ceil(s_max (1 + 1/P) N) + 2`` voxels,
  which contains its whole support for any scale ≤ ``s_max``); :func:`scatter_windows` sums window values into
  a canvas. :func:`place_dense` is the reference (every particle over the full grid) used by the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = [
    "canonical_grid",
    "extract_glimpses",
    "window_size",
    "PlacedWindows",
    "place_windows",
    "scatter_windows",
    "box_mask",
    "place_dense",
]


def canonical_grid(g: int | tuple[int, int, int], device=None, dtype=torch.float32) -> torch.Tensor:
    """Cell centres of a canonical ``gd × gh × gw`` patch, ``[gd, gh, gw, 3]`` ordered (x, y, z) in [-1,
    1]."""
    gd, gh, gw = (g, g, g) if isinstance(g, int) else g

    def c(n: int) -> torch.Tensor:
        return (2 * torch.arange(n, device=device, dtype=dtype) + 1) / n - 1.0

    zz, yy, xx = torch.meshgrid(c(gd), c(gh), c(gw), indexing="ij")
    return torch.stack([xx, yy, zz], dim=-1)


def extract_glimpses(
    volume: torch.Tensor, centers: torch.Tensor, scales: torch.Tensor, g: int
) -> torch.Tensor:
    """Trilinear glimpses ``[B, K, C, g, g, g]`` of ``volume [B, C, D, H, W]`` around
    ``centers [B, K, 3]`` with
    half-extents ``scales [B, K, 3]`` (or a float); zero outside the volume."""
    B, C = volume.shape[:2]
    K = centers.shape[1]
    if not torch.is_tensor(scales):
        scales = torch.full_like(centers, float(scales))
    base = canonical_grid(g, device=volume.device, dtype=centers.dtype)  # [g, g, g, 3]
    grid = centers[:, :, None, None, None, :] + scales[:, :, None, None, None, :] * base
    grid = grid.reshape(B, K * g, g, g, 3).to(volume.dtype)
    out = F.grid_sample(volume, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out.reshape(B, C, K, g, g, g).transpose(1, 2)


def window_size(
    spatial_shape: tuple[int, int, int], max_scale: float, patch_size: int
) -> tuple[int, int, int]:
    """Window side per axis (D, H, W) that contains the support of any particle with scale ≤ ``max_scale``."""
    return tuple(min(n, math.ceil(max_scale * (1.0 + 1.0 / patch_size) * n) + 2) for n in spatial_shape)


@dataclass
class PlacedWindows:
    """Patches sampled on each particle's window.

    values: ``[B, M, C, Nw]`` placed patch values on the window voxels (Nw = wd·wh·ww)
    index:  ``[B, M, Nw]`` linear index (into D·H·W) of each window voxel — always inside the grid
    spatial_shape: (D, H, W)
    """

    values: torch.Tensor
    index: torch.Tensor
    spatial_shape: tuple[int, int, int]


def _window_origin(
    centers: torch.Tensor, scales: torch.Tensor, spatial_shape, win, patch_size: int
) -> torch.Tensor:
    """First voxel index per axis (d, h, w) of each particle's window, ``[B, M, 3]`` (long)."""
    n = torch.tensor(
        spatial_shape[::-1], device=centers.device, dtype=centers.dtype
    )  # (W, H, D) matches (x, y, z)
    c = (centers + 1.0) * n / 2.0 - 0.5  # continuous voxel index of the centre
    h = scales * (1.0 + 1.0 / patch_size) * n / 2.0
    lo = torch.floor(c - h).long()
    wmax = torch.tensor(win[::-1], device=centers.device)
    lo = torch.minimum(lo.clamp_min(0), n.long() - wmax)
    return lo.flip(-1)  # (d, h, w)


def _window_grid(
    centers: torch.Tensor,
    scales: torch.Tensor,
    spatial_shape: tuple[int, int, int],
    max_scale: float,
    patch_size: int,
) -> tuple[torch.Tensor, torch.Tensor, tuple[int, int, int]]:
    """Canonical coordinates ``u = (q − p) / s`` of every window voxel, ``[B·M, wd, wh, ww, 3]`` (x, y,
    z), and
    the voxels' linear indices ``[B, M, Nw]``."""
    B, M = centers.shape[:2]
    D, H, W = spatial_shape
    win = window_size(spatial_shape, max_scale, patch_size)
    wd, wh, ww = win
    with torch.no_grad():
        origin = _window_origin(
            centers.detach(), scales.detach(), spatial_shape, win, patch_size
        )  # [B, M, 3]
    dev = centers.device
    ad = origin[..., 0, None] + torch.arange(wd, device=dev)  # [B, M, wd]
    ah = origin[..., 1, None] + torch.arange(wh, device=dev)
    aw = origin[..., 2, None] + torch.arange(ww, device=dev)
    qx = (2 * aw.to(centers.dtype) + 1) / W - 1.0
    qy = (2 * ah.to(centers.dtype) + 1) / H - 1.0
    qz = (2 * ad.to(centers.dtype) + 1) / D - 1.0
    s = scales.clamp_min(1e-4)
    ux = (qx - centers[..., 0:1]) / s[..., 0:1]  # [B, M, ww]
    uy = (qy - centers[..., 1:2]) / s[..., 1:2]
    uz = (qz - centers[..., 2:3]) / s[..., 2:3]
    grid = torch.stack(
        [
            ux[:, :, None, None, :].expand(B, M, wd, wh, ww),
            uy[:, :, None, :, None].expand(B, M, wd, wh, ww),
            uz[:, :, :, None, None].expand(B, M, wd, wh, ww),
        ],
        dim=-1,
    ).reshape(B * M, wd, wh, ww, 3)
    index = (
        ad[:, :, :, None, None] * (H * W) + ah[:, :, None, :, None] * W + aw[:, :, None, None, :]
    ).reshape(B, M, wd * wh * ww)
    return grid, index, win


def place_windows(
    patches: torch.Tensor,
    centers: torch.Tensor,
    scales: torch.Tensor,
    spatial_shape: tuple[int, int, int],
    max_scale: float,
) -> PlacedWindows:
    """Places ``patches [B, M, C, P, P, P]`` at ``centers [B, M, 3]`` with half-extents ``scales [B, M, 3]``
    (each ≤ ``max_scale``) onto a ``spatial_shape`` grid, evaluating each particle only on its own window.

    Zero padding: a window voxel outside the particle's box (by more than one patch cell) gets 0.
    """
    B, M, C, Pd, Ph, Pw = patches.shape
    grid, index, win = _window_grid(centers, scales, spatial_shape, max_scale, min(Pd, Ph, Pw))
    vals = F.grid_sample(
        patches.reshape(B * M, C, Pd, Ph, Pw),
        grid.to(patches.dtype),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    ).reshape(B, M, C, win[0] * win[1] * win[2])
    return PlacedWindows(values=vals, index=index, spatial_shape=spatial_shape)


def box_mask(
    centers: torch.Tensor,
    scales: torch.Tensor,
    active: torch.Tensor,
    spatial_shape: tuple[int, int, int],
    max_scale: float,
) -> torch.Tensor:
    """``[B, 1, D, H, W]`` float mask, 1 where a voxel centre lies inside the box ``p ± s`` of an
    ``active [B, M]`` particle (no gradient; each particle's window only, tested per axis)."""
    with torch.no_grad():
        B, M = centers.shape[:2]
        D, H, W = spatial_shape
        win = window_size(spatial_shape, max_scale, 1_000_000)
        origin = _window_origin(centers, scales, spatial_shape, win, 1_000_000)  # [B, M, 3] (d, h, w)
        s = scales.clamp_min(1e-4)
        inside = []
        for axis, (n, w) in enumerate(zip((D, H, W), win)):
            a = origin[..., axis, None] + torch.arange(w, device=centers.device)  # [B, M, w]
            q = (2 * a.to(centers.dtype) + 1) / n - 1.0
            k = 2 - axis  # (d, h, w) ↔ (z, y, x)
            inside.append((q - centers[..., k : k + 1]).abs() <= s[..., k : k + 1])
        m = inside[0][..., :, None, None] & inside[1][..., None, :, None] & inside[2][..., None, None, :]
        m = m & active[..., None, None, None]
        a_d = origin[..., 0, None] + torch.arange(win[0], device=centers.device)
        a_h = origin[..., 1, None] + torch.arange(win[1], device=centers.device)
        a_w = origin[..., 2, None] + torch.arange(win[2], device=centers.device)
        index = a_d[..., :, None, None] * (H * W) + a_h[..., None, :, None] * W + a_w[..., None, None, :]
        hits = scatter_windows(m.reshape(B, M, 1, -1).float(), index.reshape(B, M, -1), spatial_shape)
        return (hits > 0).float()


def scatter_windows(
    values: torch.Tensor, index: torch.Tensor, spatial_shape: tuple[int, int, int], per_particle: bool = False
) -> torch.Tensor:
    """Sums window ``values [B, M, C, Nw]`` at ``index [B, M, Nw]`` into a canvas.

    Returns ``[B, C, D, H, W]`` (sum over particles), or ``[B, M, C, D, H, W]`` with ``per_particle=True``.
    """
    B, M, C, Nw = values.shape
    N = spatial_shape[0] * spatial_shape[1] * spatial_shape[2]
    if per_particle:
        out = values.new_zeros(B, M, C, N)
        out.scatter_add_(3, index.unsqueeze(2).expand(B, M, C, Nw), values)
        return out.reshape(B, M, C, *spatial_shape)
    out = values.new_zeros(B, C, N)
    src = values.permute(0, 2, 1, 3).reshape(B, C, M * Nw)
    out.scatter_add_(2, index.reshape(B, 1, M * Nw).expand(B, C, M * Nw), src)
    return out.reshape(B, C, *spatial_shape)


def place_dense(
    patches: torch.Tensor, centers: torch.Tensor, scales: torch.Tensor, spatial_shape: tuple[int, int, int]
) -> torch.Tensor:
    """Reference placement: every particle sampled over the full grid, ``[B, M, C, D, H, W]`` (tests only)."""
    B, M, C = patches.shape[:3]
    q = canonical_grid(spatial_shape, device=centers.device, dtype=centers.dtype)  # [D, H, W, 3]
    s = scales.clamp_min(1e-4)
    grid = (q[None, None] - centers[:, :, None, None, None, :]) / s[:, :, None, None, None, :]
    out = F.grid_sample(
        patches.reshape(B * M, C, *patches.shape[3:]),
        grid.reshape(B * M, *spatial_shape, 3).to(patches.dtype),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    )
    return out.reshape(B, M, C, *spatial_shape)
