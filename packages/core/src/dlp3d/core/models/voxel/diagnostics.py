"""Per-label training diagnostics of the voxel particle models: do the particles own the objects?

Dead or misplaced particles show in the first few hundred steps, long before any metric does. Computed from a
training forward's output and the batch's instance labels (``labels [B, D, H, W]``, −1 empty), for each label
group (e.g. ``{"table": [0], "cube1": [1], "cube2": [2], "robot": [3]}``; default: table = 0, objects ≥ 1):

* ``diag/<group>/m_bg``  — mean background mask over the group's voxels (1 = the background paints it all);
* ``diag/<group>/fg``    — mean particle coverage there: Σ_m ᾱ_m for RGB (can exceed 1), π_obj for occupancy;
* ``diag/<group>/sel``   — share of the M selected particles whose mean position (proposal + offset mean,
  not the sample) lies on the group (nearest occupied voxel within 2 voxels), so a selection that keeps only
  table proposals shows at step 0;
* ``diag/empty/fg``      — the same coverage over empty voxels (paint where nothing is);
* ``diag/on``            — particles with z_t > 0.5 per sample.

Groups absent from a batch are left out of that row (never NaN).
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["label_diagnostics", "DEFAULT_GROUPS"]

DEFAULT_GROUPS: dict[str, list[int] | None] = {"table": [0], "objects": None}  # None: every label >= 1


def _group_mask(labels: torch.Tensor, ids: list[int] | None) -> torch.Tensor:
    if ids is None:
        return labels >= 1
    m = torch.zeros_like(labels, dtype=torch.bool)
    for i in ids:
        m |= labels == i
    return m


@torch.no_grad()
def label_diagnostics(
    out: dict[str, Any],
    labels: torch.Tensor,
    groups: dict[str, list[int] | None] | None = None,
    *,
    near_voxels: float = 2.0,
) -> dict[str, float]:
    """Diagnostics (see the module docstring) of a forward output ``out`` (``bg_mask [B, 1, D, H, W]``,
    ``fg_cover [B, 1, D, H, W]``, ``particles``) against ``labels [B, D, H, W]``."""
    groups = groups or DEFAULT_GROUPS
    labels = labels.long()
    B = labels.shape[0]
    spatial = labels.shape[1:]
    m_bg = out["bg_mask"].float().reshape(B, *spatial)
    cover = out["fg_cover"].float().reshape(B, *spatial)
    p = out["particles"]
    z_p = p.z_p
    if "selected" in out and "offset_mu" in out and p.proposals is not None:
        sel = out["selected"]
        z_p = torch.gather(p.proposals, 1, sel[..., None].expand(*sel.shape, 3)) + out["offset_mu"]
    res: dict[str, float] = {"diag/on": float((p.z_t.float() > 0.5).sum(-1).float().mean())}
    empty = labels < 0
    if empty.any():
        res["diag/empty/fg"] = float(cover[empty].mean())
    # the label of the occupied voxel nearest each particle's position (x indexes W, z indexes D)
    D, H, W = spatial
    sides = torch.tensor([W, H, D], dtype=torch.float32, device=labels.device)
    pos = (z_p.float().clamp(-1, 1) + 1.0) * 0.5 * (sides - 1)  # [B, M, 3] in voxel units (x, y, z)
    near_label = torch.full(p.z_t.shape, -1, dtype=torch.long, device=labels.device)
    for b in range(B):
        occ_idx = (labels[b] >= 0).nonzero()  # [N, 3] (d, h, w)
        if occ_idx.numel() == 0:
            continue
        xyz = occ_idx.flip(-1).float()
        d2 = torch.cdist(pos[b], xyz)  # [M, N]
        dmin, j = d2.min(1)
        lab = labels[b][occ_idx[j, 0], occ_idx[j, 1], occ_idx[j, 2]]
        near_label[b] = torch.where(dmin <= near_voxels, lab, torch.full_like(lab, -1))
    for name, ids in groups.items():
        g = _group_mask(labels, ids)
        if g.any():
            res[f"diag/{name}/m_bg"] = float(m_bg[g].mean())
            res[f"diag/{name}/fg"] = float(cover[g].mean())
        res[f"diag/{name}/sel"] = float(_group_mask(near_label, ids).float().mean())
    return res
