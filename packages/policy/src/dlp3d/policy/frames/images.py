"""Camera images -> 2D model input: ONE function for the representation's training data and for live frames.

A 2D particle model (2D-DLP) is trained on the ``mimicgen-rgbd`` dataset and later encodes the demos' frames
(token datasets) and the live camera images of a rollout. All three must see images prepared the same way, or
the frozen representation is fed a different distribution at rollout than it was trained on. The frames are
captured at the suite preset's ``image_size`` (128 at ``cpu`` / ``paper``) while the models work at their own
size (64 in the paper's table), so every path goes through :func:`rgb_to_model_input`:

* ``uint8 [..., H, W, 3]`` -> ``float32 [..., 3, S, S]`` in [0, 1] (``/ 255``, channels first);
* resized with antialiased bilinear interpolation (area-like averaging when shrinking, no aliasing of thin
  edges) when ``H, W != S``; unchanged (bit-exact) when the capture already has the model's size.

Per-pixel geometry of the RGB-D samples (metric depth, validity, instance labels) is resized with
:func:`resize_nearest` (a depth or a label is never averaged across an object boundary) and the intrinsics
with :func:`scale_intrinsics`.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["rgb_to_model_input", "resize_nearest", "scale_intrinsics"]


def _check_size(size: int, name: str) -> int:
    s = int(size)
    if s <= 0:
        raise ValueError(f"{name}: image size must be a positive integer, got {size!r}")
    return s


def rgb_to_model_input(rgb: np.ndarray | torch.Tensor, size: int) -> torch.Tensor:
    """``rgb [..., H, W, 3]`` uint8 -> ``[..., 3, size, size]`` float32 in [0, 1] (antialiased bilinear)."""
    s = _check_size(size, "rgb_to_model_input")
    x = torch.as_tensor(np.ascontiguousarray(rgb) if isinstance(rgb, np.ndarray) else rgb)
    if x.dtype != torch.uint8:
        raise ValueError(f"rgb_to_model_input: expected uint8 images, got dtype {x.dtype}")
    if x.ndim < 3 or x.shape[-1] != 3:
        raise ValueError(f"rgb_to_model_input: expected images [..., H, W, 3], got shape {tuple(x.shape)}")
    lead, (h, w) = x.shape[:-3], x.shape[-3:-1]
    x = x.reshape(-1, h, w, 3).permute(0, 3, 1, 2).float() / 255.0  # [N, 3, H, W]
    if (h, w) != (s, s):
        x = F.interpolate(x, size=(s, s), mode="bilinear", antialias=True, align_corners=False).clamp(0, 1)
    return x.reshape(*lead, 3, s, s)


def resize_nearest(img: torch.Tensor, size: int) -> torch.Tensor:
    """``[..., H, W]`` (any dtype: depth, bool validity, int labels) -> ``[..., size, size]`` (nearest)."""
    s = _check_size(size, "resize_nearest")
    if img.ndim < 2:
        raise ValueError(f"resize_nearest: expected [..., H, W], got shape {tuple(img.shape)}")
    lead, (h, w) = img.shape[:-2], img.shape[-2:]
    if (h, w) == (s, s):
        return img
    # nearest-exact: pixel centres map to pixel centres (plain 'nearest' shifts by half a pixel)
    flat = img.reshape(1, -1, h, w)
    out = F.interpolate(flat.double(), size=(s, s), mode="nearest-exact").to(img.dtype)
    return out.reshape(*lead, s, s)


def scale_intrinsics(K: torch.Tensor, src_hw: tuple[int, int], size: int) -> torch.Tensor:
    """Pinhole ``K [..., 3, 3]`` of ``src_hw`` images -> ``K`` of the same camera at ``size × size``.

    OpenCV integer-pixel-centre convention (:func:`dlp3d.core.geometry.camera.intrinsics_from_fovy`): focal
    lengths scale by ``s``, the principal point as ``c' = (c + 0.5) s - 0.5``."""
    n = _check_size(size, "scale_intrinsics")
    out = K.clone()
    for row, src in ((0, src_hw[1]), (1, src_hw[0])):
        s = n / float(src)
        out[..., row, row] = K[..., row, row] * s
        out[..., row, 2] = (K[..., row, 2] + 0.5) * s - 0.5
    return out
