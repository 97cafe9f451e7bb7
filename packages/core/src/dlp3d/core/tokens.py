"""Token packer: the per-particle feature vectors a policy (EC-Diffuser) consumes.

Per particle, in this order (``d`` = 3 for voxel models, 2 for image models):

    [ z_p (d) | z_s (d) | depth (1) | z_t (1) | z_f (d_obj) ]

* ``z_s`` is the scale latent as the model samples it (logit space, see :mod:`dlp3d.core.particles`);
* depth is the composition-order/depth latent ``z_c`` of image models, and 0 for voxel models (their positions
  are already 3D);
* so a voxel particle with d_obj = 4 is a 12-vector (the paper's EC-Diffuser "particle feature dim" 12).

The background latent ``z_bg [B, d_bg]`` travels next to the particle tokens (:class:`TokenBatch`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dlp3d.core.particles import Particles

__all__ = ["TokenBatch", "token_dim", "pack_tokens", "unpack_tokens"]


def token_dim(dims: int, d_obj: int) -> int:
    """Length of one particle token: 2·dims + 2 + d_obj (12 for voxels with d_obj = 4)."""
    return 2 * dims + 2 + d_obj


@dataclass
class TokenBatch:
    """``particles [B, M, token_dim]`` and ``background [B, d_bg]``; ``dims`` is the spatial dimension d."""

    particles: torch.Tensor
    background: torch.Tensor
    dims: int

    def sequence(self) -> torch.Tensor:
        """Particles plus the background as one extra token: ``[B, M + 1, max(token_dim, d_bg)]``
        (zero-padded)."""
        F = max(self.particles.shape[-1], self.background.shape[-1])
        p = torch.nn.functional.pad(self.particles, (0, F - self.particles.shape[-1]))
        bg = torch.nn.functional.pad(self.background, (0, F - self.background.shape[-1])).unsqueeze(1)
        return torch.cat([p, bg], dim=1)


def pack_tokens(particles: Particles) -> TokenBatch:
    """Packs :class:`Particles` into policy tokens (see the module docstring for the layout)."""
    p = particles
    depth = p.z_c if p.z_c is not None else torch.zeros_like(p.z_t)
    feats = torch.cat(
        [
            p.z_p.float(),
            p.z_s.float(),
            depth.float().unsqueeze(-1),
            p.z_t.float().unsqueeze(-1),
            p.z_f.float(),
        ],
        dim=-1,
    )
    return TokenBatch(particles=feats, background=p.z_bg.float(), dims=p.dims)


def unpack_tokens(tokens: TokenBatch) -> Particles:
    """Inverse of :func:`pack_tokens` (``z_c`` is restored for image tokens, dropped for voxel tokens)."""
    d = tokens.dims
    t = tokens.particles
    if t.dim() != 3 or t.shape[-1] <= 2 * d + 2:
        raise ValueError(
            f"unpack_tokens: expected particle tokens [B, M, > {2 * d + 2}], got {tuple(t.shape)}"
        )
    z_c = t[..., 2 * d] if d == 2 else None
    return Particles(
        z_p=t[..., :d],
        z_s=t[..., d : 2 * d],
        z_t=t[..., 2 * d + 1],
        z_f=t[..., 2 * d + 2 :],
        z_bg=tokens.background,
        z_c=z_c,
    )
