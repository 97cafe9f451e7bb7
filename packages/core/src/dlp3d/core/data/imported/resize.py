"""Loading an RGB-D dataset at another image size (imported frames keep their capture size on disk).

RGB: antialiased bilinear; depth, validity and labels: nearest-exact (no invented depths or labels);
intrinsics scaled in the OpenCV integer-pixel-centre convention (``f' = f s``, ``c' = (c + 0.5) s - 0.5``).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from ..readers import rgbd_to_input

__all__ = ["ResizedRGBD"]


def _nearest(img: torch.Tensor, size: int) -> torch.Tensor:
    lead, (h, w) = img.shape[:-2], img.shape[-2:]
    if (h, w) == (size, size):
        return img
    out = F.interpolate(img.reshape(1, -1, h, w).double(), size=(size, size), mode="nearest-exact")
    return out.to(img.dtype).reshape(*lead, size, size)


def _bilinear(rgb: torch.Tensor, size: int) -> torch.Tensor:
    lead, (h, w) = rgb.shape[:-3], rgb.shape[-2:]
    if (h, w) == (size, size):
        return rgb
    x = rgb.reshape(-1, 3, h, w)
    x = F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return x.clamp(0, 1).reshape(*lead, 3, size, size)


def _scale_K(K: torch.Tensor, hw: tuple[int, int], size: int) -> torch.Tensor:
    out = K.clone()
    for row, src in ((0, hw[1]), (1, hw[0])):
        s = size / float(src)
        out[..., row, row] = K[..., row, row] * s
        out[..., row, 2] = (K[..., row, 2] + 0.5) * s - 0.5
    return out


class ResizedRGBD(Dataset):
    """The samples of an :class:`~dlp3d.core.data.readers.RGBDDataset` at ``size × size`` pixels."""

    def __init__(self, base: Any, size: int):
        if isinstance(size, bool) or int(size) <= 0:
            raise ValueError(f"image_size: expected a positive integer (pixels), got {size!r}")
        self.base, self.size = base, int(size)
        self.manifest = getattr(base, "manifest", None)

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict[str, Any]:
        s = self.base[index]
        hw = tuple(s["depth"].shape[-2:])
        n = self.size
        depth = _nearest(s["depth"], n)
        valid = _nearest(s["valid"], n)
        rgb = _bilinear(s["rgb"], n)
        return {
            **s,
            "x": rgbd_to_input(rgb, depth, valid, s["near"], s["far"]),
            "rgb": rgb,
            "depth": depth,
            "valid": valid,
            "labels": _nearest(s["labels"], n),
            "K": _scale_K(s["K"], hw, n),
        }
