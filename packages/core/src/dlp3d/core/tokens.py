"""The particle token layout: the per-particle feature vector a policy (EC-Diffuser) reads, defined once.

Per particle, in this order (``d`` = 3 for voxel models, 2 for image models):

    [ z_p (d) | z_s (d) | depth (1) | z_t (1) | z_f (d_obj) | trailing columns (optional) ]

* ``z_s`` is the scale latent as the model samples it (logit space, see :mod:`dlp3d.core.particles`);
* depth is the composition-order latent ``z_c`` of image models, and 0 for voxel models (their positions are
  already 3D; the column keeps both layouts aligned);
* a voxel particle with d_obj = 4 is a 12-vector (the paper's EC-Diffuser "particle feature dim" 12);
* trailing columns belong to the caller (the multi-view policy appends a one-hot of each particle's camera,
  :func:`dlp3d.policy.tokens_dataset.particle_tokens`); :func:`unpack_tokens` drops them.

The background latent ``z_bg [B, d_bg]`` travels beside the particle tokens, not inside them.
"""

from __future__ import annotations

import torch

from dlp3d.core.particles import Particles

__all__ = ["token_dim", "pack_tokens", "unpack_tokens"]


def token_dim(dims: int, d_obj: int) -> int:
    """Length of one particle token without trailing columns: 2·dims + 2 + d_obj (12: voxels, d_obj = 4)."""
    return 2 * dims + 2 + d_obj


def pack_tokens(p: Particles) -> torch.Tensor:
    """``Particles`` -> float tokens ``[B, M, token_dim(d, d_obj)]`` (layout in the module docstring).

    Image particles (``d = 2``) must carry ``z_c``: their depth column is not optional."""
    if p.dims == 3:
        depth = torch.zeros_like(p.z_t)
    elif p.z_c is None:
        raise ValueError("pack_tokens: image particles need z_c (composition order) for the depth column")
    else:
        depth = p.z_c
    return torch.cat([p.z_p, p.z_s, depth[..., None], p.z_t[..., None], p.z_f], dim=-1).float()


def unpack_tokens(tokens: torch.Tensor, z_bg: torch.Tensor, dims: int, n_trailing: int = 0) -> Particles:
    """Inverse of :func:`pack_tokens`: ``tokens [B, M, F]`` (``F`` = token_dim + ``n_trailing``) and
    ``z_bg [B, G]`` -> ``Particles``; ``z_c`` is restored for image tokens, the depth column dropped for voxel
    tokens. ``z_t`` is clamped to [0, 1] (denoised plans may overshoot it slightly)."""
    d = dims
    if tokens.dim() != 3 or tokens.shape[-1] - n_trailing <= 2 * d + 2:
        raise ValueError(
            f"unpack_tokens: expected particle tokens [B, M, > {2 * d + 2} + {n_trailing} trailing], "
            f"got {tuple(tokens.shape)}"
        )
    end = tokens.shape[-1] - n_trailing
    return Particles(
        z_p=tokens[..., :d],
        z_s=tokens[..., d : 2 * d],
        z_t=tokens[..., 2 * d + 1].clamp(0.0, 1.0),
        z_f=tokens[..., 2 * d + 2 : end],
        z_bg=z_bg,
        z_c=tokens[..., 2 * d] if d == 2 else None,
    )
