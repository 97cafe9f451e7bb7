"""M-of-K particle selection that keeps the kept proposals apart.

The DLP rule keeps the M proposals with the smallest uncertainty score. On robot frames the appearance-aware
K-means prior puts two or three compact clusters on one 4–5 cm cube, and their small traces are exactly what
the rule prefers, so several particles land on the same cube and split it (object recall ≈ 0.6 on MimicGen).
:func:`select_spread` is the same rule with greedy non-maximum suppression: after each pick, proposals
within ``min_distance`` of it move behind every unsuppressed one (they are taken only if fewer than M remain).
"""

from __future__ import annotations

import torch

__all__ = ["select_spread"]


@torch.no_grad()
def select_spread(score: torch.Tensor, pos: torch.Tensor, m: int, min_distance: float) -> torch.Tensor:
    """Indices ``[B, m]`` of the kept proposals, in pick order. ``score [B, K]``: smaller is kept first;
    ``pos [B, K, d]``: the proposals' positions (normalised units); ``min_distance``: suppression radius in
    the same units (0 = the plain m smallest scores, as ``topk``)."""
    if min_distance <= 0:
        return torch.topk(-score, m, dim=1).indices
    B, K = score.shape
    if m > K:
        raise ValueError(f"cannot keep {m} of {K} proposals")
    dist = torch.cdist(pos.float(), pos.float())  # [B, K, K]
    picked = torch.zeros(B, K, dtype=torch.bool, device=score.device)
    suppressed = torch.zeros_like(picked)
    # the rank of each score stands in for the score, so the suppression offset K always dominates it
    rank = torch.argsort(torch.argsort(score, dim=1), dim=1).float()
    rows = torch.arange(B, device=score.device)
    out = []
    for _ in range(m):
        key = rank + K * suppressed.float()
        key = key.masked_fill(picked, float("inf"))
        j = key.argmin(1)  # [B]
        out.append(j)
        picked[rows, j] = True
        suppressed |= dist[rows, j] < min_distance
    return torch.stack(out, 1)
