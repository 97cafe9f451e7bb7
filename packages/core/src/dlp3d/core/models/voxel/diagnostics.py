"""Per-label training diagnostics of the voxel particle models (:mod:`dlp3d.core.models.common.diagnostics`
defines them): the voxel models' forward output read as that function's tensors."""

from __future__ import annotations

from typing import Any

import torch

from dlp3d.core.models.common.diagnostics import DEFAULT_GROUPS
from dlp3d.core.models.common.diagnostics import label_diagnostics as _label_diagnostics

__all__ = ["label_diagnostics", "DEFAULT_GROUPS"]


@torch.no_grad()
def label_diagnostics(
    out: dict[str, Any],
    labels: torch.Tensor,
    groups: dict[str, list[int] | None] | None = None,
    *,
    near_voxels: float = 2.0,
    box_side: torch.Tensor | None = None,
) -> dict[str, float]:
    """Diagnostics of a forward output ``out`` (``bg_mask [B, 1, D, H, W]``, ``fg_cover [B, 1, D, H, W]``,
    ``particles``) against ``labels [B, D, H, W]``; a particle's position is its mean (proposal + offset
    mean, not the sample); ``box_side [B, M, 3]``: each box's side as a fraction of the grid's (the placement
    half-extent in normalised units)."""
    p = out["particles"]
    z_p = p.z_p
    if "selected" in out and "offset_mu" in out and p.proposals is not None:
        sel = out["selected"]
        z_p = torch.gather(p.proposals, 1, sel[..., None].expand(*sel.shape, 3)) + out["offset_mu"]
    return _label_diagnostics(
        out["bg_mask"], out["fg_cover"], z_p, p.z_t, labels, groups, near=near_voxels, box_side=box_side
    )
