"""Per-label training diagnostics of the particle models: do the particles own the objects?

Dead or misplaced particles show in the first few hundred steps, long before any metric does. Computed from a
training forward and the batch's instance labels (``labels [B, *S]``: voxels ``[B, D, H, W]`` with −1 for
empty voxels, images ``[B, H, W]`` with 0 for the background), for each label group (e.g. ``{"table": [0],
"object1": [1], "object2": [2], "robot": [3]}``; default: table = 0, objects ≥ 1):

* ``diag/<group>/m_bg``  — mean background mask over the group's cells (1 = the background paints it all);
* ``diag/<group>/fg``    — mean particle coverage there (Σ_m of the particles' masks; can exceed 1 for voxel
  RGB models, whose alphas are not normalised);
* ``diag/<group>/sel``   — share of the M kept particles whose mean position lies on the group, so a
  selection that keeps only table proposals shows at step 0. A particle takes the label of the nearest
  labelled cell within ``near`` cells (voxels: empty cells are unlabelled), or, with ``prefer_objects``, the
  label of the nearest object cell (label ≥ 1) within ``near`` when there is one (images: every pixel is
  labelled, so without it a particle a pixel beside a 4-pixel cube counts as background);
* ``diag/empty/fg``      — the same coverage over empty cells (labels < 0: paint where nothing is);
* ``diag/on``            — particles with z_t > 0.5 per sample;
* ``diag/box_side``      — with ``box_side``: the median side of the on particles' boxes as a fraction of the
  scene's side (a particle drawn over half the image cannot draw a 3-pixel cube crisply).

Groups absent from a batch are left out of that row (never NaN). Used by 3D-DLP-V/-VC (voxels) and by
2D-DLP / 3D-DLP-D (images) alike.
"""

from __future__ import annotations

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
    m_bg: torch.Tensor,
    cover: torch.Tensor,
    z_p: torch.Tensor,
    z_t: torch.Tensor,
    labels: torch.Tensor,
    groups: dict[str, list[int] | None] | None = None,
    *,
    near: float = 2.0,
    prefer_objects: bool = False,
    box_side: torch.Tensor | None = None,
) -> dict[str, float]:
    """Diagnostics (module docstring). ``m_bg``, ``cover``: background mask and summed particle coverage,
    ``[B, *S]`` (any shape with ``B · prod(S)`` elements); ``z_p [B, M, d]``: the particles' mean positions in
    normalised coordinates ([-1, 1]; x indexes the last spatial axis, y the one before, z the first of three);
    ``z_t [B, M]``; ``labels [B, *S]``; ``box_side [B, M, d]``: each particle's box side per axis as a
    fraction of the scene's side."""
    groups = groups or DEFAULT_GROUPS
    labels = labels.long()
    B, spatial = labels.shape[0], tuple(labels.shape[1:])
    m_bg = m_bg.float().reshape(B, *spatial)
    cover = cover.float().reshape(B, *spatial)
    on = z_t.float() > 0.5
    res: dict[str, float] = {"diag/on": float(on.sum(-1).float().mean())}
    if box_side is not None and on.any():
        res["diag/box_side"] = float(box_side.float().mean(-1)[on].median())
    empty = labels < 0
    if empty.any():
        res["diag/empty/fg"] = float(cover[empty].mean())
    # the label of the labelled cell nearest each particle's position
    sides = torch.tensor(spatial[::-1], dtype=torch.float32, device=labels.device)  # (W, H[, D])
    pos = (z_p.float().clamp(-1, 1) + 1.0) * 0.5 * (sides - 1)  # [B, M, d] in cell units, x first
    near_label = torch.full(z_t.shape, -1, dtype=torch.long, device=labels.device)
    for b in range(B):
        idx = (labels[b] >= 0).nonzero()  # [N, d] in axis order (d, h, w) / (h, w)
        if idx.numel() == 0:
            continue
        dmin, j = torch.cdist(pos[b], idx.flip(-1).float()).min(1)
        lab = labels[b][tuple(idx[j].T)]
        lab = torch.where(dmin <= near, lab, torch.full_like(lab, -1))
        obj = (labels[b] >= 1).nonzero()
        if prefer_objects and obj.numel():
            omin, oj = torch.cdist(pos[b], obj.flip(-1).float()).min(1)
            lab = torch.where(omin <= near, labels[b][tuple(obj[oj].T)], lab)
        near_label[b] = lab
    for name, ids in groups.items():
        g = _group_mask(labels, ids)
        if g.any():
            res[f"diag/{name}/m_bg"] = float(m_bg[g].mean())
            res[f"diag/{name}/fg"] = float(cover[g].mean())
        res[f"diag/{name}/sel"] = float(_group_mask(near_label, ids).float().mean())
    return res
