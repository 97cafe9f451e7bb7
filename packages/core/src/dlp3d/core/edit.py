"""Latent editing of particles: move, scale or remove one particle, then ``model.decode`` the result.

Each helper returns a new :class:`~dlp3d.core.particles.Particles` (the input is not modified).
``particle`` is
the particle index m; ``sample`` restricts the edit to one batch element (default: every sample).
"""

from __future__ import annotations

import torch

from dlp3d.core.particles import Particles

__all__ = ["move_particle", "scale_particle", "remove_particle"]


def _mask(p: Particles, particle: int, sample: int | None) -> torch.Tensor:
    """``[B, M]`` bool selecting particle ``particle`` (in ``sample`` or every sample)."""
    B, M = p.z_t.shape
    if not -M <= particle < M:
        raise IndexError(f"particle index {particle} out of range for {M} particles")
    if sample is not None and not -B <= sample < B:
        raise IndexError(f"sample index {sample} out of range for a batch of {B}")
    m = torch.zeros(B, M, dtype=torch.bool, device=p.z_t.device)
    if sample is None:
        m[:, particle] = True
    else:
        m[sample, particle] = True
    return m


def move_particle(p: Particles, particle: int, delta, sample: int | None = None) -> Particles:
    """Adds ``delta`` (d numbers, normalised coordinates, order (x, y[, z])) to the particle's position
    z_p."""
    delta = torch.as_tensor(delta, dtype=p.z_p.dtype, device=p.z_p.device).reshape(-1)
    if delta.numel() != p.dims:
        raise ValueError(
            f"move_particle: delta needs {p.dims} numbers (x, y{', z' if p.dims == 3 else ''}), "
            f"got {delta.numel()}"
        )
    m = _mask(p, particle, sample).unsqueeze(-1)
    return p.replace(z_p=torch.where(m, p.z_p + delta, p.z_p))


def scale_particle(p: Particles, particle: int, factor: float, sample: int | None = None) -> Particles:
    """Multiplies the particle's box side ``sigmoid(z_s)`` by ``factor`` (> 0) on every axis."""
    if not factor > 0:
        raise ValueError(f"scale_particle: factor must be > 0, got {factor}")
    s = (torch.sigmoid(p.z_s) * factor).clamp(1e-4, 1 - 1e-4)
    m = _mask(p, particle, sample).unsqueeze(-1)
    return p.replace(z_s=torch.where(m, torch.logit(s), p.z_s))


def remove_particle(p: Particles, particle: int, sample: int | None = None) -> Particles:
    """Switches the particle off (transparency z_t = 0)."""
    m = _mask(p, particle, sample)
    return p.replace(z_t=torch.where(m, torch.zeros_like(p.z_t), p.z_t))
