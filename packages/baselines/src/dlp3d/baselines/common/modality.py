"""Which input modality a baseline is built for, and validation of the batches it receives.

The three modalities of the paper's reconstruction tables:

* ``rgb_voxels`` — ``x [B, 3, D, H, W]`` RGB in [0, 1] (needs ``occ [B, 1, D, H, W]`` for the chroma term);
* ``occ_voxels`` — ``x [B, 1, D, H, W]`` occupancy in {0, 1};
* ``rgbd``       — ``x [B, 4, H, W]`` RGB + normalised depth in [0, 1] (multi-view: ``[B, V, 4, H, W]``).

The modality is read from the dataset description handed to ``build()`` (``kind`` and ``channels`` of a
:class:`dlp3d.core.data.registry.DatasetSpec`, or a mapping with those keys).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import torch

__all__ = ["Modality", "MODALITIES", "modality_from_info", "spatial_dims", "in_channels", "check_input"]

Modality = Literal["rgb_voxels", "occ_voxels", "rgbd"]
MODALITIES: tuple[str, ...] = ("rgb_voxels", "occ_voxels", "rgbd")

_BY_KIND = {("voxels", 3): "rgb_voxels", ("voxels", 1): "occ_voxels", ("rgbd", 4): "rgbd"}


def _get(info: Any, key: str) -> Any:
    if isinstance(info, Mapping):
        return info.get(key)
    return getattr(info, key, None)


def modality_from_info(info: Any) -> str:
    """``rgb_voxels`` / ``occ_voxels`` / ``rgbd`` from a dataset spec (``kind``, ``channels``), or a modality
    name given directly."""
    if isinstance(info, str):
        if info not in MODALITIES:
            raise ValueError(f"modality {info!r} is not one of {list(MODALITIES)}")
        return info
    kind, channels = _get(info, "kind"), _get(info, "channels")
    if kind is None or channels is None:
        raise ValueError(
            f"dataset info {info!r} has no 'kind'/'channels'; pass a DatasetSpec or a mapping "
            "{'kind': 'voxels'|'rgbd', 'channels': 1|3|4}"
        )
    try:
        return _BY_KIND[(str(kind), int(channels))]
    except KeyError:
        raise ValueError(
            f"no baseline modality for dataset kind={kind!r} with channels={channels}; supported: "
            "voxels/3 (RGB voxels), voxels/1 (occupancy voxels), rgbd/4 (RGB-D images)"
        ) from None


def spatial_dims(modality: str) -> int:
    """3 for voxel modalities, 2 for RGB-D images."""
    return 2 if modality == "rgbd" else 3


def in_channels(modality: str) -> int:
    return {"rgb_voxels": 3, "occ_voxels": 1, "rgbd": 4}[modality]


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
