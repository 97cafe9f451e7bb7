"""The input modality of a dataset, named once for every model family, protocol and table.

The three modalities of the paper's reconstruction tables:

* ``rgb_voxels`` — ``x [B, 3, D, H, W]`` RGB in [0, 1] (with ``occ [B, 1, D, H, W]``): 3D-DLP-VC, AE, VAE;
* ``occ_voxels`` — ``x [B, 1, D, H, W]`` occupancy in {0, 1}: 3D-DLP-V, AE, VAE;
* ``rgbd``       — ``x [B, 4, H, W]`` RGB + normalised depth in [0, 1] (multi-view ``[B, V, 4, H, W]``):
  3D-DLP-D, 2D-DLP (on its RGB), AE, VAE, SAVi, SLATE.

A dataset declares its modality through its registration's ``kind`` and ``channels``
(:class:`dlp3d.core.data.registry.DatasetSpec`); :func:`modality_of` reads it from there.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

__all__ = ["Modality", "MODALITIES", "modality_of", "spatial_dims", "in_channels"]

Modality = Literal["rgb_voxels", "occ_voxels", "rgbd"]
MODALITIES: tuple[str, ...] = ("rgb_voxels", "occ_voxels", "rgbd")

_BY_KIND = {("voxels", 3): "rgb_voxels", ("voxels", 1): "occ_voxels", ("rgbd", 4): "rgbd"}


def _get(info: Any, key: str) -> Any:
    if isinstance(info, Mapping):
        return info.get(key)
    return getattr(info, key, None)


def modality_of(info: Any) -> str:
    """``rgb_voxels`` / ``occ_voxels`` / ``rgbd`` of a dataset spec or dataset info (anything with ``kind``
    and ``channels``, or a mapping with those keys), or a modality name given directly (checked)."""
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
            f"no modality for dataset kind={kind!r} with channels={channels}; supported: voxels/3 (RGB "
            "voxels), voxels/1 (occupancy voxels), rgbd/4 (RGB-D images)"
        ) from None


def spatial_dims(modality: str) -> int:
    """3 for voxel modalities, 2 for RGB-D images."""
    return 2 if modality_of(modality) == "rgbd" else 3


def in_channels(modality: str) -> int:
    """Model-input channels of a modality: 3, 1 or 4."""
    return {"rgb_voxels": 3, "occ_voxels": 1, "rgbd": 4}[modality_of(modality)]
