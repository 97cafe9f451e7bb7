"""Foreground adjusted Rand index (FG-ARI) of a model's entity masks against instance labels.

Beyond the paper (which shows decompositions only as figures): a standard object-discovery score. For each
sample, every ground-truth *foreground* element (voxel or pixel with instance label ``k ≥ 1``;
table/background ``0`` and empty ``-1`` are excluded) is assigned to the entity with the largest mask value —
the background mask, when the model has one, is one more candidate, so foreground explained by the
background counts as an error.
ARI (Hubert & Arabie 1985) between that assignment and the instance labels:

``ARI = (Σ_ij C(n_ij, 2) − E) / (½ (Σ_i C(a_i, 2) + Σ_j C(b_j, 2)) − E)``,
``E = Σ_i C(a_i, 2) · Σ_j C(b_j, 2) / C(n, 2)``

with ``n_ij`` the contingency table, ``a_i``/``b_j`` its marginals. As scikit-learn: when the denominator is 0
(both labelings trivially equal — e.g. one object and one entity) ARI = 1. A sample with no foreground gives
NaN. Vectorised over the batch with one ``bincount``.
"""

from __future__ import annotations

import torch

__all__ = ["foreground_ari", "object_recall", "entity_assignment"]


def _comb2(x: torch.Tensor) -> torch.Tensor:
    return x * (x - 1) / 2


def entity_assignment(entity_masks: torch.Tensor, bg_mask: torch.Tensor | None = None) -> torch.Tensor:
    """The entity each element is assigned to, as FG-ARI scores it: the argmax over the entity masks
    ``[B, E, *S]`` and, when given, the background mask ``[B, 1, *S]`` (index ``E``). Returns ``[B, N]``
    (elements flattened)."""
    masks = entity_masks
    if bg_mask is not None:
        if (
            bg_mask.shape[0] != masks.shape[0]
            or bg_mask.shape[1] != 1
            or bg_mask.shape[2:] != masks.shape[2:]
        ):
            raise ValueError(
                f"bg_mask: expected {(masks.shape[0], 1, *masks.shape[2:])}, got {tuple(bg_mask.shape)}"
            )
        masks = torch.cat([masks, bg_mask.to(masks.dtype)], 1)
    if not torch.isfinite(masks).all():
        raise ValueError("entity_masks/bg_mask: contain NaN or inf")
    return masks.flatten(2).argmax(1)


def foreground_ari(
    entity_masks: torch.Tensor, labels: torch.Tensor, bg_mask: torch.Tensor | None = None
) -> torch.Tensor:
    """entity_masks ``[B, E, *S]`` (soft), labels ``[B, *S]`` int64, bg_mask ``[B, 1, *S]`` or None.

    Returns ``[B]`` float64 FG-ARI.
    """
    if entity_masks.ndim < 3:
        raise ValueError(f"entity_masks: expected [B, E, *spatial], got shape {tuple(entity_masks.shape)}")
    if labels.shape[0] != entity_masks.shape[0] or labels.shape[1:] != entity_masks.shape[2:]:
        raise ValueError(
            f"foreground_ari: labels {tuple(labels.shape)} do not match entity_masks "
            f"{tuple(entity_masks.shape)} (expected labels [B, *spatial])"
        )
    pred = entity_assignment(entity_masks, bg_mask)  # [B, N]
    B, E = entity_masks.shape[0], entity_masks.shape[1] + (bg_mask is not None)
    lab = labels.flatten(1).long()
    fg = lab >= 1
    n_true = int(lab.max().clamp_min(0)) + 1
    # contingency counts per sample: index = b * (E * T) + pred * T + label
    idx = (torch.arange(B, device=lab.device)[:, None] * (E * n_true) + pred * n_true + lab.clamp_min(0))[fg]
    cont = torch.bincount(idx, minlength=B * E * n_true).view(B, E, n_true).double()
    n = cont.sum((1, 2))
    sum_ij = _comb2(cont).sum((1, 2))
    sum_a = _comb2(cont.sum(2)).sum(1)
    sum_b = _comb2(cont.sum(1)).sum(1)
    total = _comb2(n)
    expected = torch.where(total > 0, sum_a * sum_b / total.clamp_min(1), torch.zeros_like(total))
    max_index = 0.5 * (sum_a + sum_b)
    denom = max_index - expected
    ari = torch.where(
        denom != 0,
        (sum_ij - expected) / torch.where(denom != 0, denom, torch.ones_like(denom)),
        torch.ones_like(denom),
    )
    return torch.where(n > 0, ari, torch.full_like(ari, float("nan")))


def object_recall(entity_masks: torch.Tensor, labels: torch.Tensor, threshold: float = 0.5) -> torch.Tensor:
    """Share of the objects (instance labels ``k ≥ 1``) of which ONE entity's mask covers at least
    ``threshold`` of the voxels / pixels: ``max_m Σ_{u ∈ k} mask_m(u) / |k| ≥ threshold``.

    entity_masks ``[B, E, *S]`` (soft, background excluded), labels ``[B, *S]``. Returns ``[B]`` float64
    (NaN for a sample without objects). Pass labels with excluded instances (e.g. the robot) set to 0.
    """
    if labels.shape[0] != entity_masks.shape[0] or labels.shape[1:] != entity_masks.shape[2:]:
        raise ValueError(
            f"object_recall: labels {tuple(labels.shape)} do not match entity_masks "
            f"{tuple(entity_masks.shape)} (expected labels [B, *spatial])"
        )
    B, E = entity_masks.shape[:2]
    lab = labels.flatten(1).long()
    n_lab = int(lab.max().clamp_min(0)) + 1
    masks = entity_masks.flatten(2).double()  # [B, E, N]
    onehot = torch.zeros(B, n_lab, lab.shape[1], dtype=torch.float64, device=lab.device)
    onehot.scatter_(1, lab.clamp_min(0).unsqueeze(1), (lab >= 0).double().unsqueeze(1))
    size = onehot.sum(2)[:, 1:]  # [B, n_lab - 1] voxels per object
    covered = torch.einsum("ben,bkn->bek", masks, onehot[:, 1:])  # [B, E, n_lab - 1]
    frac = covered.amax(1) / size.clamp_min(1)
    present = size > 0
    hit = ((frac >= threshold) & present).double().sum(1)
    n_obj = present.double().sum(1)
    return torch.where(n_obj > 0, hit / n_obj.clamp_min(1), torch.full_like(n_obj, float("nan")))
