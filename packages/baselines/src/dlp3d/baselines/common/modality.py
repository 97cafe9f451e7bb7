"""Validation of the batches a baseline receives, per input modality.

The modalities (``rgb_voxels``, ``occ_voxels``, ``rgbd``) and how a dataset declares its one are defined once
in :mod:`dlp3d.core.data.modality`; the baselines read it from the dataset description handed to
``build()`` (:func:`dlp3d.core.data.modality.modality_of`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from dlp3d.core.data.modality import in_channels, spatial_dims

__all__ = ["check_input"]


def check_input(
    batch: Any, modality: str, *, allow_views: bool = True, need_occ: bool = False
) -> torch.Tensor:
    """Validates ``batch['x']`` for ``modality`` and returns it (float32 view of the input).

    Raises ``TypeError``/``ValueError`` naming the key and the problem: missing key, wrong rank or channel
    count, empty spatial axes, NaN/inf values. ``need_occ`` also checks ``batch['occ']`` (RGB-voxel loss).
    """
    if not isinstance(batch, Mapping):
        raise TypeError(f"batch must be a dict of tensors, got {type(batch).__name__}")
    if "x" not in batch:
        raise KeyError(f"batch has no 'x' (model input); keys present: {sorted(batch)}")
    x = batch["x"]
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"batch['x'] must be a torch.Tensor, got {type(x).__name__}")
    c = in_channels(modality)
    nd = spatial_dims(modality)
    layout = "[B, C, D, H, W]" if nd == 3 else "[B, C, H, W] (or [B, V, C, H, W])"
    ok_rank = x.ndim == nd + 2 or (allow_views and modality == "rgbd" and x.ndim == nd + 3)
    if not ok_rank:
        raise ValueError(f"batch['x'] for {modality} must be {layout} with C={c}, got shape {tuple(x.shape)}")
    if x.shape[-nd - 1] != c:
        raise ValueError(
            f"batch['x'] for {modality} must have {c} channels on axis {x.ndim - nd - 1}, got shape "
            f"{tuple(x.shape)}"
        )
    if x.numel() == 0 or min(x.shape[-nd:]) == 0:
        raise ValueError(f"batch['x'] is empty (shape {tuple(x.shape)})")
    if not torch.isfinite(x).all():
        raise ValueError("batch['x'] contains NaN or inf values")
    if need_occ:
        occ = batch.get("occ")
        if not isinstance(occ, torch.Tensor):
            raise KeyError(
                "batch['occ'] (ground-truth occupancy [B, 1, D, H, W]) is required by the RGB-voxel loss"
            )
        if occ.shape[0] != x.shape[0] or tuple(occ.shape[-nd:]) != tuple(x.shape[-nd:]) or occ.ndim != x.ndim:
            raise ValueError(
                f"batch['occ'] shape {tuple(occ.shape)} does not match batch['x'] shape {tuple(x.shape)}"
            )
    return x.float()
