"""Slot attention (Locatello et al., 2020) and the soft position embedding shared by SAVi and SLATE.

Slot attention is permutation *equivariant* in its slots: permuting the initial slots permutes the output
slots and their attention masks identically. Nothing in this module breaks that symmetry (no per-slot
parameters), which the baselines' tests check.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["SlotAttention", "SoftPositionEmbed", "coord_grid"]


def coord_grid(
    size: tuple[int, int], device: torch.device, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    """``[H, W, 4]`` grid of (x, y, 1 − x, 1 − y) with x, y pixel centres in [0, 1] (x indexes W)."""
    h, w = size
    ys = (torch.arange(h, device=device, dtype=dtype) + 0.5) / h
    xs = (torch.arange(w, device=device, dtype=dtype) + 0.5) / w
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy, 1.0 - gx, 1.0 - gy], dim=-1)


class SoftPositionEmbed(nn.Module):
    """Adds a learned linear map of the 4-channel coordinate grid to a channels-last feature map.

    Works at any resolution (the grid is built for the input's size), ``[B, H, W, C] -> [B, H, W, C]``.
    """

    def __init__(self, channels: int):
        super().__init__()
        self.proj = nn.Linear(4, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        grid = coord_grid((x.shape[1], x.shape[2]), x.device, self.proj.weight.dtype)
        return x + self.proj(grid).to(x.dtype)


class SlotAttention(nn.Module):
    """Iterative competitive attention of ``K`` slots over ``N`` input features.

    forward(inputs [B, N, d_in], slots [B, K, d_slot]) -> (slots [B, K, d_slot], attn [B, K, N]) where
    ``attn`` is the last iteration's softmax over *slots* (it sums to 1 over K at every input location) —
    the per-slot soft segmentation mask.
    """

    def __init__(self, d_in: int, d_slot: int, iters: int, mlp_hidden: int, eps: float = 1e-8):
        super().__init__()
        if iters < 1:
            raise ValueError(f"slot attention needs iters >= 1, got {iters}")
        self.iters, self.eps, self.scale = iters, eps, d_slot**-0.5
        self.norm_in = nn.LayerNorm(d_in)
        self.norm_slots = nn.LayerNorm(d_slot)
        self.norm_mlp = nn.LayerNorm(d_slot)
        self.to_q = nn.Linear(d_slot, d_slot, bias=False)
        self.to_k = nn.Linear(d_in, d_slot, bias=False)
        self.to_v = nn.Linear(d_in, d_slot, bias=False)
        self.gru = nn.GRUCell(d_slot, d_slot)
        self.mlp = nn.Sequential(nn.Linear(d_slot, mlp_hidden), nn.ReLU(), nn.Linear(mlp_hidden, d_slot))

    def forward(self, inputs: torch.Tensor, slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, k, d = slots.shape
        inputs = self.norm_in(inputs)
        keys, values = self.to_k(inputs), self.to_v(inputs)  # [B, N, d]
        attn = None
        for _ in range(self.iters):
            prev = slots
            q = self.to_q(self.norm_slots(slots))  # [B, K, d]
            logits = torch.einsum("bkd,bnd->bkn", q, keys) * self.scale
            attn = logits.float().softmax(dim=1).to(values.dtype)  # competition between slots
            weights = attn + self.eps
            weights = weights / weights.sum(dim=-1, keepdim=True)  # weighted mean over inputs
            updates = torch.einsum("bkn,bnd->bkd", weights, values)
            slots = self.gru(updates.reshape(b * k, d).float(), prev.reshape(b * k, d).float()).reshape(
                b, k, d
            )
            slots = slots + self.mlp(self.norm_mlp(slots))
        return slots, attn
