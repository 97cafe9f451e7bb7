"""Token normalisation for the diffusion policy.

- Particle tokens ``[.., M, F]``: z-scored **per attribute** (each of the F columns), statistics pooled over
  particles, frames and episodes — so every particle is normalised identically (permutation equivariance is
  preserved).
- Actions ``[.., A]``, proprio ``[.., P]`` and background ``[.., G]``: z-scored per dimension.

Attributes whose spread is (numerically) zero — e.g. the depth column of voxel particle tokens, which is
always 0 — get std 1 so they map to 0 and back exactly.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import torch
from torch import nn

__all__ = ["TokenNormalizer", "STREAMS"]

#: the denoised streams and the axes of one frame's entry: particles are [M, F], the others [D]
STREAMS = ("action", "proprio", "bg", "particles")
_MIN_STD = 1e-6


class TokenNormalizer(nn.Module):
    """Per-stream affine normaliser held as buffers (saved with the policy's weights).

    ``dims`` maps each present stream to its width (particles: F). Streams with width 0 are absent.
    """

    def __init__(self, dims: Mapping[str, int]):
        super().__init__()
        self.streams = tuple(k for k in STREAMS if dims.get(k, 0) > 0)
        for k in self.streams:
            self.register_buffer(f"{k}_mean", torch.zeros(dims[k]))
            self.register_buffer(f"{k}_std", torch.ones(dims[k]))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    @torch.no_grad()
    def fit(self, episodes: Iterable[Mapping[str, torch.Tensor]]) -> TokenNormalizer:
        """Fits the statistics on episodes (mappings stream -> ``[T, D]``; particles ``[T, M, F]``)."""
        sums: dict[str, torch.Tensor] = {}
        sq: dict[str, torch.Tensor] = {}
        count: dict[str, int] = {}
        for ep in episodes:
            for k in self.streams:
                v = torch.as_tensor(ep[k], dtype=torch.float64).reshape(
                    -1, getattr(self, f"{k}_mean").numel()
                )
                if not torch.isfinite(v).all():
                    raise ValueError(f"TokenNormalizer.fit: stream {k!r} contains NaN/inf values")
                sums[k] = sums.get(k, 0) + v.sum(0)
                sq[k] = sq.get(k, 0) + (v * v).sum(0)
                count[k] = count.get(k, 0) + v.shape[0]
        for k in self.streams:
            if count.get(k, 0) == 0:
                raise ValueError(f"TokenNormalizer.fit: no data for stream {k!r} (empty episodes?)")
            mean = sums[k] / count[k]
            var = (sq[k] / count[k] - mean * mean).clamp_min(0.0)
            std = var.sqrt()
            std = torch.where(std < _MIN_STD, torch.ones_like(std), std)
            getattr(self, f"{k}_mean").copy_(mean.float())
            getattr(self, f"{k}_std").copy_(std.float())
        self.fitted.fill_(True)
        return self

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return (x - getattr(self, f"{key}_mean")) / getattr(self, f"{key}_std")

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return x * getattr(self, f"{key}_std") + getattr(self, f"{key}_mean")

    def normalize_all(self, streams: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: self.normalize(k, v) for k, v in streams.items() if k in self.streams}

    def unnormalize_all(self, streams: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: self.unnormalize(k, v) for k, v in streams.items() if k in self.streams}
