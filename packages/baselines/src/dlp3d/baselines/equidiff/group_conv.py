"""Exact C4 (90° rotations about z) group convolutions on voxel grids, in plain torch.

Voxel tensors are ``[B, C, D, H, W]`` with D<->z, H<->y, W<->x. The generator ``r`` of C4 is the rotation by
+90° about the grid's vertical axis through its centre: ``(x, y, z) -> (-y, x, z)``; on the tensor it is
:func:`rot_z`. A **regular field** with ``C`` channels is stored as ``[B, C * 4, D, H, W]`` (channel
``c * 4 + k`` = orientation ``k`` of field ``c``); under ``r`` it transforms as

    (r . f)[c, k] = rot_z(f[c, k - 1])        (spatial rotation + cyclic shift of the orientation axis)

- :class:`C4LiftingConv3d` maps an ordinary (trivial-representation) input to a regular field: orientation
  ``k`` is the convolution with the filter rotated ``k`` times.
- :class:`C4GroupConv3d` maps regular fields to regular fields: orientation ``k`` uses the filter rotated
  ``k`` times with its input-orientation axis rolled by ``k``.
- :class:`C4FieldNorm` (GroupNorm over whole fields), pointwise nonlinearities and 2x2x2 pooling (on even
  grids) commute with the action, and biases are shared over orientations, so stacks of these layers are
  exactly equivariant (up to float rounding); :func:`orientation_features` pools space away, leaving
  ``[B, C, 4]`` features that a rotation of the input shifts cyclically along the last axis.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "rot_z",
    "rotate_xy",
    "C4LiftingConv3d",
    "C4GroupConv3d",
    "C4FieldNorm",
    "orientation_features",
]


def rot_z(x: torch.Tensor, k: int = 1) -> torch.Tensor:
    """Rotates voxel grids ``[..., D, H, W]`` by ``k`` x 90° about z: the voxel at (x, y) moves to (-y, x)."""
    return torch.rot90(x, k, dims=(-1, -2))


def rotate_xy(v: torch.Tensor, k: torch.Tensor | int, pairs: tuple[tuple[int, int], ...]) -> torch.Tensor:
    """Rotates the (x, y) component pairs ``pairs`` of vectors ``v [..., n]`` by ``k`` x 90° about z.

    ``k`` is an int or a tensor broadcastable to ``v[..., 0]`` (e.g. ``[B, 1]`` for per-sample rotations).
    """
    k = torch.as_tensor(k, device=v.device)
    ang = k.to(v.dtype) * (math.pi / 2)
    c, s = torch.cos(ang).round(), torch.sin(ang).round()  # exact 0/±1
    out = v.clone()
    for i, j in pairs:
        x, y = v[..., i], v[..., j]
        out[..., i] = c * x - s * y
        out[..., j] = s * x + c * y
    return out


def _check_kernel(k: int) -> None:
    if k % 2 != 1:
        raise ValueError(f"C4 group convolutions need an odd kernel size ('same' padding), got {k}")


class C4LiftingConv3d(nn.Module):
    """Trivial input ``[B, Cin, D, H, W]`` -> regular field ``[B, Cout * 4, D, H, W]`` (stride 1)."""

    def __init__(self, c_in: int, c_out: int, kernel: int = 3):
        super().__init__()
        _check_kernel(kernel)
        self.c_out = c_out
        self.weight = nn.Parameter(torch.empty(c_out, c_in, kernel, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(c_out))
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))

    def full_weight(self) -> torch.Tensor:
        w = torch.stack([rot_z(self.weight, k) for k in range(4)], dim=1)  # [Co, 4, Ci, k, k, k]
        return w.flatten(0, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv3d(x, self.full_weight(), self.bias.repeat_interleave(4), padding="same")


class C4GroupConv3d(nn.Module):
    """Regular field ``[B, Cin * 4, ...]`` -> regular field ``[B, Cout * 4, ...]`` (stride 1, same pad)."""

    def __init__(self, c_in: int, c_out: int, kernel: int = 3):
        super().__init__()
        _check_kernel(kernel)
        self.weight = nn.Parameter(torch.empty(c_out, c_in, 4, kernel, kernel, kernel))
        self.bias = nn.Parameter(torch.zeros(c_out))
        nn.init.kaiming_uniform_(self.weight.view(c_out, c_in * 4, kernel, kernel, kernel), a=math.sqrt(5))

    def full_weight(self) -> torch.Tensor:
        # orientation k: W_k[:, :, s] = rot^k( W[:, :, s - k] )
        w = torch.stack([rot_z(torch.roll(self.weight, k, dims=2), k) for k in range(4)], dim=1)
        return w.flatten(0, 1).flatten(1, 2)  # [Co * 4, Ci * 4, k, k, k]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv3d(x, self.full_weight(), self.bias.repeat_interleave(4), padding="same")


class C4FieldNorm(nn.GroupNorm):
    """GroupNorm whose groups hold whole fields (all 4 orientations), hence equivariant."""

    def __init__(self, n_fields: int, groups: int = 8):
        groups = math.gcd(groups, n_fields)
        super().__init__(groups, n_fields * 4)


def orientation_features(x: torch.Tensor) -> torch.Tensor:
    """Regular field ``[B, C * 4, D, H, W]`` -> ``[B, C, 4]`` (spatial mean; invariant to space, the input's
    rotation shows as a cyclic shift of the last axis)."""
    b, c4 = x.shape[:2]
    return x.mean(dim=(-3, -2, -1)).view(b, c4 // 4, 4)
