"""The particle representation produced by ``encode(x)`` of the particle models (3D-DLP-V/-VC/-D, 2D-DLP).

Names follow the paper. For M foreground particles in d = 3 (voxels) or d = 2 (images) dimensions:

z_p  ``[B, M, d]``    position: keypoint in normalised coordinates, ordered (x, y[, z]) in [-1, 1]
z_s  ``[B, M, d]``    scale latent in logit space: the particle box side, as a fraction of the grid/image
side, is
                      ``sigmoid(z_s)`` per axis (:attr:`Particles.scale`); the box is ``z_p ± sigmoid(z_s)``
z_t  ``[B, M]``       transparency (presence) in [0, 1]: 0 = the particle is switched off
z_f  ``[B, M, d_obj]`` appearance features (what the particle decoder turns into a local patch)
z_bg ``[B, d_bg]``    background latent (decoded to the full-resolution background)
z_c  ``[B, M]``       composition order / depth (image models only; None for voxels)
proposals ``[B, K, d]`` the prior's K keypoint proposals the particles were selected from (None if unknown)
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import torch

__all__ = ["Particles"]


@dataclass
class Particles:
    """A batch of particles (see the module docstring for each field)."""

    z_p: torch.Tensor
    z_s: torch.Tensor
    z_t: torch.Tensor
    z_f: torch.Tensor
    z_bg: torch.Tensor
    z_c: torch.Tensor | None = None
    proposals: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.z_p.dim() != 3:
            raise ValueError(f"Particles.z_p: expected [B, M, d], got shape {tuple(self.z_p.shape)}")
        B, M, d = self.z_p.shape
        checks = {"z_s": (B, M, d), "z_t": (B, M)}
        for name, shape in checks.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(
                    f"Particles.{name}: expected shape {shape}, got {tuple(getattr(self, name).shape)}"
                )
        if self.z_f.dim() != 3 or tuple(self.z_f.shape[:2]) != (B, M):
            raise ValueError(f"Particles.z_f: expected [B={B}, M={M}, d_obj], got {tuple(self.z_f.shape)}")
        if self.z_bg.dim() != 2 or self.z_bg.shape[0] != B:
            raise ValueError(f"Particles.z_bg: expected [B={B}, d_bg], got {tuple(self.z_bg.shape)}")
        if self.z_c is not None and tuple(self.z_c.shape) != (B, M):
            raise ValueError(f"Particles.z_c: expected [B={B}, M={M}], got {tuple(self.z_c.shape)}")

    @property
    def batch_size(self) -> int:
        return self.z_p.shape[0]

    @property
    def n_particles(self) -> int:
        """M: particles per sample."""
        return self.z_p.shape[1]

    @property
    def dims(self) -> int:
        """Spatial dimension d (3 for voxels, 2 for images)."""
        return self.z_p.shape[2]

    @property
    def scale(self) -> torch.Tensor:
        """Box side per axis as a fraction of the grid side, ``sigmoid(z_s)`` ``[B, M, d]``."""
        return torch.sigmoid(self.z_s)

    def replace(self, **changes) -> Particles:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)

    def to(self, *args, **kwargs) -> Particles:
        return Particles(
            **{
                f.name: (v.to(*args, **kwargs) if torch.is_tensor(v) else v)
                for f in fields(self)
                for v in [getattr(self, f.name)]
            }
        )

    def detach(self) -> Particles:
        return Particles(
            **{
                f.name: (v.detach() if torch.is_tensor(v) else v)
                for f in fields(self)
                for v in [getattr(self, f.name)]
            }
        )

    def permute(self, perm: torch.Tensor) -> Particles:
        """Reorders the particles of every sample by ``perm [M]`` (or ``[B, M]``)."""
        B, M = self.z_t.shape
        if perm.dim() == 1:
            perm = perm.unsqueeze(0).expand(B, M)

        def g(t: torch.Tensor | None) -> torch.Tensor | None:
            if t is None:
                return None
            idx = perm if t.dim() == 2 else perm.unsqueeze(-1).expand(B, M, t.shape[-1])
            return torch.gather(t, 1, idx)

        return self.replace(
            z_p=g(self.z_p), z_s=g(self.z_s), z_t=g(self.z_t), z_f=g(self.z_f), z_c=g(self.z_c)
        )
