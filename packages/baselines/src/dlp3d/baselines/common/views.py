"""Multi-view RGB-D batches (``x [B, V, 4, H, W]``): the per-image baselines fold views into the batch."""

from __future__ import annotations

import torch

__all__ = ["fold_views", "unfold_views"]


def fold_views(x: torch.Tensor, spatial: int) -> tuple[torch.Tensor, int | None]:
    """``[B, V, C, *S] -> [B·V, C, *S]`` (returns V); unchanged (V = None) without a view axis."""
    if x.ndim == spatial + 3:
        b, v = x.shape[:2]
        return x.reshape(b * v, *x.shape[2:]), v
    return x, None


def unfold_views(x: torch.Tensor | None, views: int | None) -> torch.Tensor | None:
    """Inverse of :func:`fold_views` for any tensor whose first axis is B·V."""
    if x is None or views is None:
        return x
    return x.reshape(x.shape[0] // views, views, *x.shape[1:])
