"""Trilinear 3D spatial transformers: glimpse extraction and compact-support patch placement.

Conventions (ARCHITECTURE.md): volumes ``[B, C, D, H, W]``, positions (x, y, z) in [-1, 1] with
``align_corners=False`` voxel centres. A particle at position ``p`` with scale ``s`` (per axis, the box
side as a
fraction of the grid side, i.e. the box's half-extent in normalised units) covers the box ``p ± s``; its
canonical patch coordinate ``u ∈ [-1, 1]³`` maps to ``p + s · u``.

* :func:`extract_glimpses` samples every particle's ``g³`` glimpse directly from the shared volume — the
  volume is never repeated per particle: with one scale for all (the attribute glimpses) each particle's
  window of source voxels is read and the trilinear weights are applied as three 1-D interpolation matrices
  (the glimpse grid is axis-aligned, so trilinear sampling is separable); with per-particle scales, ONE
  ``grid_sample`` over a ``[B, K·g, g, g, 3]`` grid.
* Separable trilinear sampling (:func:`interp_matrix`) equals ``grid_sample(mode="bilinear",
  padding_mode="zeros", align_corners=False)`` on such grids — values and gradients — at a fraction of its
  cost (batched matmuls instead of per-point gathers); it runs in fp32 with autocast off, as grid_sample does.
* :func:`place_windows` places decoded patches back with zero padding (compact support): each particle is
  evaluated only on the voxels of its own axis-aligned window (side ``ceil(s_max (1 + 1/P) N) + 2`` voxels,
  which contains its whole support for any scale ≤ ``s_max``), separably; :func:`scatter_windows` sums window
  values into a canvas. :func:`place_dense` is the reference (every particle over the full grid) used by the
  tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = [
    "canonical_grid",
    "interp_matrix",
    "extract_glimpses",
    "extract_glimpses_grid_sample",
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


def interp_matrix(ix: torch.Tensor, lo: torch.Tensor, w: int) -> torch.Tensor:
    """1-D linear-interpolation weights ``[..., n, w]`` of continuous source indices ``ix [..., n]`` (voxel
    units, cell centres at integers) onto the ``w`` source cells ``lo .. lo + w − 1`` (``lo [...]`` long):
    ``1 − f`` on ``floor(ix)``, ``f`` on ``floor(ix) + 1`` (``f = ix − floor(ix)``, differentiable in ``ix``).
    A tap outside those cells gets no weight — zero padding, when the cells lie inside the source.

    The product of three such matrices (x, y, z) is exactly grid_sample's trilinear weight.
    """
    i0 = torch.floor(ix.detach())
    f = (ix - i0).unsqueeze(-1)
    rel = (i0.long() - lo.unsqueeze(-1)).unsqueeze(-1)  # [..., n, 1] window position of the lower tap
    j = torch.arange(w, device=ix.device)
    return (j == rel).to(ix.dtype) * (1.0 - f) + (j == rel + 1).to(ix.dtype) * f


def _axis_taps(
    centers: torch.Tensor, scales: torch.Tensor, g: int, spatial_shape, win
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per volume axis (d, h, w): the glimpse samples' continuous voxel indices ``[B, K, g]`` and the first
    voxel ``[B, K]`` of each particle's source window (clamped inside the grid)."""
    base = (2 * torch.arange(g, device=centers.device, dtype=centers.dtype) + 1) / g - 1.0  # [g]
    out = []
    for axis, (n, w) in enumerate(zip(spatial_shape, win)):
        k = 2 - axis  # (d, h, w) ↔ (z, y, x)
        u = centers[..., k : k + 1] + scales[..., k : k + 1] * base  # [B, K, g] normalised
        ix = (u + 1.0) * (n / 2.0) - 0.5
        lo = torch.floor(ix.detach().amin(-1)).long().clamp_(0, n - w)
        out.append((ix, lo))
    return out


def extract_glimpses(
    volume: torch.Tensor, centers: torch.Tensor, scales: torch.Tensor | float, g: int
) -> torch.Tensor:
    """Trilinear glimpses ``[B, K, C, g, g, g]`` of ``volume [B, C, D, H, W]`` around
    ``centers [B, K, 3]`` with
    half-extents ``scales [B, K, 3]`` (or a float); zero outside the volume.

    With a float scale (the attribute glimpses: side ``glimpse_ratio`` for every proposal) each particle reads
    only its window of ``ceil(s·(1 − 1/g)·N) + 2`` voxels per axis and the trilinear weights are applied
    separably (:func:`interp_matrix`); per-particle scales use one ``grid_sample``
    (:func:`extract_glimpses_grid_sample`, the same values; as fast here as the separable path over a window
    bounded by the largest scale).
    """
    if torch.is_tensor(scales):
        return extract_glimpses_grid_sample(volume, centers, scales, g)
    s_max = float(scales)
    B, C, D, H, W = volume.shape
    K = centers.shape[1]
    with torch.autocast(volume.device.type, enabled=False):
        vol = volume.float()
        centers = centers.float()
        scales = torch.full_like(centers, s_max)
        # taps per axis: the samples span s·(1 − 1/g)·n voxels, so at most ceil(that) + 2 source voxels
        win = tuple(min(n, math.ceil(s_max * (1.0 - 1.0 / g) * n) + 2) for n in (D, H, W))
        wd, wh, ww = win
        (iz, lz), (iy, ly), (ix, lx) = _axis_taps(centers, scales, g, (D, H, W), win)
        # each particle's source window [C, wd, wh, ww]: one advanced index into the view of all windows of
        # the volume (unfold: no copy) — a read of the window only, never a copy of the volume per particle
        wins = vol.unfold(2, wd, 1).unfold(3, wh, 1).unfold(4, ww, 1)  # [B, C, D', H', W', wd, wh, ww]
        bi = torch.arange(B, device=volume.device)[:, None]
        src = wins[bi, :, lz, ly, lx]  # [B, K, C, wd, wh, ww]
        ax = interp_matrix(ix, lx, ww)  # [B, K, g, ww]
        ay = interp_matrix(iy, ly, wh).unsqueeze(2)  # [B, K, 1, g, wh]
        az = interp_matrix(iz, lz, wd).unsqueeze(2)
        t = src.reshape(B, K, C * wd * wh, ww) @ ax.transpose(-1, -2)  # [B, K, C·wd·wh, g]
        t = ay.unsqueeze(3) @ t.reshape(B, K, C, wd, wh, g)  # [B, K, C, wd, g, g]
        t = az @ t.reshape(B, K, C, wd, g * g)  # [B, K, C, g, g·g]
        return t.reshape(B, K, C, g, g, g)


def extract_glimpses_grid_sample(
    volume: torch.Tensor, centers: torch.Tensor, scales: torch.Tensor | float, g: int
) -> torch.Tensor:
    """:func:`extract_glimpses` with one ``grid_sample`` over a ``[B, K·g, g, g, 3]`` grid (any scales; the
    reference the separable path is tested against)."""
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


def _window_axes(
    centers: torch.Tensor,
    scales: torch.Tensor,
    spatial_shape: tuple[int, int, int],
    max_scale: float,
    patch_size: int,
) -> tuple[list[torch.Tensor], torch.Tensor, tuple[int, int, int]]:
    """Per axis (d, h, w), the canonical coordinate ``u = (q − p) / s`` of every window voxel ``[B, M, w_a]``
    (separable: along one axis it depends only on that axis' index), and the window voxels' linear indices
    ``[B, M, Nw]`` (raster order d, h, w)."""
    B, M = centers.shape[:2]
    D, H, W = spatial_shape
    win = window_size(spatial_shape, max_scale, patch_size)
    with torch.no_grad():
        origin = _window_origin(
            centers.detach(), scales.detach(), spatial_shape, win, patch_size
        )  # [B, M, 3]
    dev = centers.device
    s = scales.clamp_min(1e-4)
    us, axes = [], []
    for axis, (n, w) in enumerate(zip(spatial_shape, win)):
        a = origin[..., axis, None] + torch.arange(w, device=dev)  # [B, M, w] voxel indices
        q = (2 * a.to(centers.dtype) + 1) / n - 1.0
        k = 2 - axis  # (d, h, w) ↔ (z, y, x)
        us.append((q - centers[..., k : k + 1]) / s[..., k : k + 1])
        axes.append(a)
    ad, ah, aw = axes
    index = (
        ad[:, :, :, None, None] * (H * W) + ah[:, :, None, :, None] * W + aw[:, :, None, None, :]
    ).reshape(B, M, win[0] * win[1] * win[2])
    return us, index, win


def place_windows(
    patches: torch.Tensor,
    centers: torch.Tensor,
    scales: torch.Tensor,
    spatial_shape: tuple[int, int, int],
    max_scale: float,
) -> PlacedWindows:
    """Places ``patches [B, M, C, P, P, P]`` at ``centers [B, M, 3]`` with half-extents ``scales [B, M, 3]``
    (each ≤ ``max_scale``) onto a ``spatial_shape`` grid, evaluating each particle only on its own window.

    Zero padding: a window voxel outside the particle's box (by more than one patch cell) gets 0. The
    trilinear sampling of the patch at the window voxels is separable: three batched matmuls with the 1-D
    interpolation matrices (:func:`interp_matrix`; the same values and gradients as ``grid_sample``).
    """
    B, M, C, Pd, Ph, Pw = patches.shape
    (ud, uh, uw), index, win = _window_axes(centers, scales, spatial_shape, max_scale, min(Pd, Ph, Pw))
    wd, wh, ww = win
    zero = torch.zeros(B, M, dtype=torch.long, device=centers.device)
    dt = patches.dtype

    def mat(u: torch.Tensor, p: int) -> torch.Tensor:  # [B, M, w, p] weights of the p patch cells
        return interp_matrix(((u + 1.0) * p - 1.0) / 2.0, zero, p).to(dt)

    az, ah, aw = mat(ud, Pd), mat(uh, Ph), mat(uw, Pw)
    t = patches.reshape(B, M, C * Pd * Ph, Pw) @ aw.transpose(-1, -2)  # [B, M, C·Pd·Ph, ww]
    t = ah[:, :, None, None] @ t.reshape(B, M, C, Pd, Ph, ww)  # [B, M, C, Pd, wh, ww]
    t = az.unsqueeze(2) @ t.reshape(B, M, C, Pd, wh * ww)  # [B, M, C, wd, wh·ww]
    return PlacedWindows(values=t.reshape(B, M, C, wd * wh * ww), index=index, spatial_shape=spatial_shape)


def box_mask(
    centers: torch.Tensor,
    scales: torch.Tensor,
    active: torch.Tensor,
    spatial_shape: tuple[int, int, int],
    max_scale: float,
) -> torch.Tensor:
    """``[B, 1, D, H, W]`` float mask, 1 where a voxel centre lies inside the box ``p ± s`` of an
    ``active [B, M]`` particle (no gradient; each particle's window only, tested per axis).

    A box is the product of one index interval per axis, so the number of boxes covering each voxel is
    ``Σ_m Iz[m, d] · Iy[m, h] · Ix[m, w]`` (per-axis 0/1 indicators): one batched ``[D·H, M] @ [M, W]``
    matmul (exact in fp32: sums of at most M ones), never a per-particle pass over a window or the grid.
    """
    with torch.no_grad(), torch.autocast(centers.device.type, enabled=False):
        B, M = centers.shape[:2]
        D, H, W = spatial_shape
        dev = centers.device
        centers, scales = centers.float(), scales.float()
        win = window_size(spatial_shape, max_scale, 1_000_000)
        origin = _window_origin(centers, scales, spatial_shape, win, 1_000_000)  # [B, M, 3] (d, h, w)
        s = scales.clamp_min(1e-4)
        ind = []
        for axis, (n, w) in enumerate(zip((D, H, W), win)):
            a = torch.arange(n, device=dev)  # every voxel index along this axis
            q = (2 * a.to(centers.dtype) + 1) / n - 1.0
            k = 2 - axis  # (d, h, w) ↔ (z, y, x)
            o = origin[..., axis, None]
            inside = (q - centers[..., k : k + 1]).abs() <= s[..., k : k + 1]  # [B, M, n]
            ind.append((inside & (a >= o) & (a < o + w)).float())
        iz, iy, ix = ind
        izy = (iz * active.float()[..., None]).unsqueeze(-1) * iy.unsqueeze(-2)  # [B, M, D, H]
        cover = izy.reshape(B, M, D * H).transpose(1, 2) @ ix  # [B, D·H, W] boxes covering each voxel
        return (cover > 0.5).float().reshape(B, 1, D, H, W)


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
