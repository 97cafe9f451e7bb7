"""Multi-view 2D-DLP / 3D-DLP-D: one shared single-view model applied to every camera view of a sample.

A multi-view sample has ``x [B, V, C, H, W]`` (ARCHITECTURE.md). Each view is encoded independently by the
same model (views folded into the batch axis — one forward, no loop over views) and the per-view particles are
concatenated into one token set of ``V · M`` particles: the policy tables' "multi-view 2D-DLP" baseline.
Positions stay in each view's own image coordinates, so :func:`encode_multiview` also returns the view index
of every particle (``view_ids [B, V · M]``, view-major: particles ``v·M … v·M + M − 1`` come from view ``v``).
"""

from __future__ import annotations

import torch

from dlp3d.core.models.base import ReconOutput
from dlp3d.core.particles import Particles

__all__ = ["fold_views", "encode_multiview", "merge_view_particles", "unfold_recon"]


def fold_views(x: torch.Tensor, name: str = "x") -> tuple[torch.Tensor, int, int]:
    """``[B, V, C, H, W] -> ([B · V, C, H, W], B, V)``."""
    if x.dim() != 5:
        raise ValueError(f"{name}: expected multi-view [B, V, C, H, W], got shape {tuple(x.shape)}")
    b, v = x.shape[:2]
    return x.reshape(b * v, *x.shape[2:]), b, v


def merge_view_particles(p: Particles, b: int, v: int) -> tuple[Particles, torch.Tensor]:
    """Per-view particles (batch ``B · V``) → one set per sample: z_p/z_s/z_f ``[B, V·M, ·]``, z_t/z_c
    ``[B, V·M]``, z_bg ``[B, V·d_bg]`` (views' backgrounds concatenated), proposals ``[B, V·K, 2]``;
    plus ``view_ids [B, V·M]`` (int64)."""
    m = p.n_particles

    def cat(t: torch.Tensor | None) -> torch.Tensor | None:
        if t is None:
            return None
        return t.reshape(b, v * t.shape[1], *t.shape[2:])

    merged = Particles(
        z_p=cat(p.z_p),
        z_s=cat(p.z_s),
        z_t=cat(p.z_t),
        z_f=cat(p.z_f),
        z_bg=p.z_bg.reshape(b, -1),
        z_c=cat(p.z_c),
        proposals=cat(p.proposals),
    )
    view_ids = torch.arange(v, device=p.z_p.device).repeat_interleave(m).expand(b, v * m)
    return merged, view_ids


@torch.no_grad()
def encode_multiview(model, x: torch.Tensor) -> tuple[Particles, torch.Tensor]:
    """Encodes every view of ``x [B, V, C, H, W]`` with ``model`` (an image particle model, eval mode for
    deterministic tokens) → ``(Particles with V·M particles, view_ids [B, V·M])``."""
    flat, b, v = fold_views(x)
    return merge_view_particles(model.encode(flat), b, v)


def unfold_recon(out: ReconOutput, b: int, v: int) -> ReconOutput:
    """Per-view outputs (batch ``B · V``) → the multi-view layout: recon ``[B, V, C, H, W]`` (same layout as
    ``x``); entity masks ``[B, V·M, V, H, W]`` (particle ``e`` of view ``v`` has mass only in view ``v``);
    bg_mask ``[B, 1, V, H, W]``; keypoints/scales ``[B, V·M, 2]`` (in their own view's image coordinates);
    presence ``[B, V·M]``."""
    recon = out.recon.reshape(b, v, *out.recon.shape[1:])
    masks = None
    if out.entity_masks is not None:
        m, h, w = out.entity_masks.shape[1:]
        per = out.entity_masks.reshape(b, v, m, h, w)
        masks = per.new_zeros(b, v, m, v, h, w)
        idx = torch.arange(v, device=per.device)
        masks[:, idx, :, idx] = per.permute(1, 0, 2, 3, 4)  # [V, B, M, H, W] into the diagonal blocks
        masks = masks.reshape(b, v * m, v, h, w)
    bg = None if out.bg_mask is None else out.bg_mask.reshape(b, v, *out.bg_mask.shape[2:])[:, None]

    def cat(t):
        return None if t is None else t.reshape(b, v * t.shape[1], *t.shape[2:])

    return ReconOutput(
        recon=recon,
        entity_masks=masks,
        bg_mask=bg,
        keypoints=cat(out.keypoints),
        scales=cat(out.scales),
        presence=cat(out.presence),
    )
