"""2D spatial transformer: glimpse extraction from a shared image and glimpse placement on the canvas.

A particle with position ``pos = (x, y)`` and scale ``s = (s_x, s_y)`` (fraction of the image side, in (0, 1))
owns the axis-aligned box ``[pos − s, pos + s]`` in normalised coordinates (side ``2 s`` in normalised units,
i.e. ``s`` of the image side). A ``g × g`` glimpse samples that box at its own pixel centres
``pos + s · b``, ``b = (2 i + 1) / g − 1`` (align_corners=False convention everywhere).

- :func:`extract_glimpses` samples all particles' glimpses with ONE ``grid_sample`` call on the shared image,
  using a grid of shape ``[B, N · g, g, 2]`` (the image is never repeated per particle).
- :func:`place_glimpses` is the inverse map: each canvas pixel ``u`` reads the patch at ``(u − pos) / s``,
  with zero padding, so a placed patch has compact support (nothing leaks outside its box).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["glimpse_grid", "extract_glimpses", "place_glimpses", "box_masks", "pixel_grid"]


def _centres(n: int, device, dtype) -> torch.Tensor:
    return (2.0 * torch.arange(n, device=device, dtype=dtype) + 1.0) / n - 1.0


def pixel_grid(h: int, w: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Normalised (x, y) pixel centres of an ``h × w`` image, ``[h, w, 2]``."""
    gy, gx = torch.meshgrid(_centres(h, device, dtype), _centres(w, device, dtype), indexing="ij")
    return torch.stack([gx, gy], -1)


def glimpse_grid(pos: torch.Tensor, scale: torch.Tensor, g: int) -> torch.Tensor:
    """Sampling grid of the glimpses. pos, scale ``[B, N, 2]`` → ``[B, N · g, g, 2]`` (x, y)."""
    b, n, _ = pos.shape
    base = pixel_grid(g, g, pos.device, pos.dtype)  # [g, g, 2]
    grid = pos[:, :, None, None, :] + scale[:, :, None, None, :] * base  # [B, N, g, g, 2]
    return grid.reshape(b, n * g, g, 2)


def extract_glimpses(img: torch.Tensor, pos: torch.Tensor, scale: torch.Tensor, g: int) -> torch.Tensor:
    """Bilinear glimpses from a shared image.

    img ``[B, C, H, W]``, pos/scale ``[B, N, 2]`` → ``[B, N, C, g, g]``. Zero padding outside the image.
    """
    b, c = img.shape[:2]
    n = pos.shape[1]
    grid = glimpse_grid(pos.float(), scale.float(), g)  # sampled in fp32 (bf16 coordinates are too coarse)
    out = F.grid_sample(
        img.float(), grid, mode="bilinear", padding_mode="zeros", align_corners=False
    )  # [B, C, N·g, g]
    return out.reshape(b, c, n, g, g).permute(0, 2, 1, 3, 4)


def place_glimpses(
    patches: torch.Tensor, pos: torch.Tensor, scale: torch.Tensor, h: int, w: int
) -> torch.Tensor:
    """Places patches on an ``h × w`` canvas (inverse STN, zero padding = compact support).

    patches ``[B, N, C, g, g]``, pos/scale ``[B, N, 2]`` → ``[B, N, C, h, w]``.
    """
    b, n, c, gh, gw = patches.shape
    pos, scale = pos.float(), scale.float()  # placement in fp32 (bf16 coordinates are too coarse)
    u = pixel_grid(h, w, pos.device, pos.dtype)  # [h, w, 2]
    grid = (u[None, None] - pos[:, :, None, None, :]) / scale[:, :, None, None, :]  # [B, N, h, w, 2]
    out = F.grid_sample(
        patches.float().reshape(b * n, c, gh, gw),
        grid.reshape(b * n, h, w, 2),
        mode="bilinear",
        padding_mode="zeros",
        align_corners=False,
    )
    return out.reshape(b, n, c, h, w)


def box_masks(pos: torch.Tensor, scale: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Hard indicator of each particle's box ``|u − pos| ≤ s`` (per axis). ``[B, N, 2] → [B, N, h, w]``."""
    pos, scale = pos.float(), scale.float()
    u = pixel_grid(h, w, pos.device, pos.dtype)
    d = (u[None, None] - pos[:, :, None, None, :]).abs() <= scale[:, :, None, None, :]
    return d.all(-1).to(pos.dtype)
