"""What every reconstruction model (3D-DLP variants and baselines) returns for evaluation."""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["ReconOutput"]


@dataclass
class ReconOutput:
    """Evaluation-time output of ``model.reconstruct(batch)``.

    recon:        same layout as the target ``x`` — RGB voxels ``[B, 3, D, H, W]`` in [0, 1], occupancy
                  probability ``[B, 1, D, H, W]``, RGB-D ``[B, 4, H, W]`` (depth normalised like the input).
    entity_masks: ``[B, E, *spatial]`` soft masks in [0, 1] per entity (particle or slot), or None.
    bg_mask:      ``[B, 1, *spatial]`` background mask, or None.
    keypoints:    ``[B, E, d]`` entity positions in normalised coordinates (x, y[, z]), or None.
    scales:       ``[B, E, d]`` entity extents (normalised, full box side), or None.
    presence:     ``[B, E]`` per-entity presence/transparency in [0, 1], or None.
    """

    recon: torch.Tensor
    entity_masks: torch.Tensor | None = None
    bg_mask: torch.Tensor | None = None
    keypoints: torch.Tensor | None = None
    scales: torch.Tensor | None = None
    presence: torch.Tensor | None = None
