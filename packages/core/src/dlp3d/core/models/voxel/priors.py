"""Keypoint priors of the voxel models: K proposals ``kp [B, K, 3]`` (x, y, z) with covariances
``[B, K, 3, 3]``.

* :func:`kmeans_prior_rgb` — the paper's appearance-aware K-means (3D-DLP-VC): sRGB → linear → XYZ (D65) →
  CIELAB, concatenated with the normalised position (6-D), whitened per sample and per dimension over the kept
  voxels; the kept set is the top-``N_keep`` voxels by lightness L* (equal L*: lower raster index first);
  only the candidate (occupied) voxels are gathered and converted, never the full grid; ``n_samp`` voxels
  are sampled ∝ L*,
  seeded with k-means++ and refined with Lloyd iterations; every kept voxel is then re-assigned and each
  cluster's anchor is the L*-weighted mean of its voxels' *positions*, with the L*-weighted intra-cluster
  covariance plus a ridge.
* :func:`kmeans_prior_occ` — geometry-only K-means on occupied voxel positions (3D-DLP-V); ``N_keep``
  occupied voxels are chosen uniformly at random (all of them when there are fewer) and ``n_samp`` sampled
  uniformly; anchors/covariances are unweighted.
* :class:`SSMPrior` — the ablation priors: the grid is tiled into ``k³ = K`` patches and each patch's
  spatial softmax gives one proposal (mean and covariance of the softmax distribution). ``raw=True`` ("SSM
  raw") applies it to the raw voxels (channel mean); ``raw=False`` ("SSM") to a heatmap from a small 3D CNN
  shared by all patches (learned end-to-end through the particle positions).

All K-means work is batched over the batch and vectorised over clusters and samples (only k-means++ seeding
is sequential, one vectorised step per centre, as the algorithm is defined), runs without gradients in fp32,
and draws its randomness from ``generator`` (a ``torch.Generator``) or, if None, from torch's global RNG — so
a trainer that saves/restores the RNG state resumes bit-exactly.

Fallbacks (never a crash or NaN): a sample whose kept voxels carry (almost) no weight — an empty grid, or one
whose occupied voxels are all black (L* = 0: invisible to a lightness-weighted prior, as documented by the
authors) — gets ``K`` proposals on a fixed ``ceil(K^(1/3))³`` lattice of cell centres (first K in raster
order)
with covariance ``fallback_var · I``. A cluster that ends up with no weight keeps its k-means centre's
position
with covariance ``fallback_var · I`` (so it ranks as the least confident). K is always exactly as configured;
with fewer distinct voxels than K, several proposals coincide.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from dlp3d.core.models.common.blocks import ConvBlock

__all__ = [
    "Proposals",
    "srgb_to_linear",
    "rgb_to_lab",
    "voxel_positions",
    "lattice_proposals",
    "weighted_kmeans",
    "cluster_stats",
    "kmeans_proposals",
    "kmeans_prior_rgb",
    "kmeans_prior_occ",
    "SSMPrior",
]

_D65_XYZ = (0.95047, 1.0, 1.08883)
_RGB2XYZ = (
    (0.4124564, 0.3575761, 0.1804375),
    (0.2126729, 0.7151522, 0.0721750),
    (0.0193339, 0.1191920, 0.9503041),
)


@dataclass
class Proposals:
    """Keypoint proposals: ``kp [B, K, 3]`` positions (x, y, z) in [-1, 1], ``cov [B, K, 3, 3]``
    uncertainty."""

    kp: torch.Tensor
    cov: torch.Tensor


def srgb_to_linear(c: torch.Tensor) -> torch.Tensor:
    """sRGB in [0, 1] → linear RGB (IEC 61966-2-1)."""
    c = c.clamp(0.0, 1.0)
    return torch.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _luminance(rgb: torch.Tensor) -> torch.Tensor:
    """CIE Y of sRGB ``[B, 3, N]`` → ``[B, N]`` (the same values as ``srgb_to_linear`` + the XYZ Y row,
    computed
    with fewer full-size temporaries: this runs over every voxel of the grid)."""
    t = rgb.clamp(0.0, 1.0)
    hi = (t + 0.055).mul_(1.0 / 1.055).pow_(2.4)
    lin = torch.where(t <= 0.04045, t * (1.0 / 12.92), hi)
    w = torch.tensor(_RGB2XYZ[1], dtype=lin.dtype, device=lin.device)
    return torch.einsum("c,bcn->bn", w, lin)


def _lab_f(t: torch.Tensor) -> torch.Tensor:
    d = 6.0 / 29.0
    return torch.where(t > d**3, t.clamp_min(1e-12) ** (1.0 / 3.0), t / (3 * d * d) + 4.0 / 29.0)


def rgb_to_lab(rgb: torch.Tensor) -> torch.Tensor:
    """sRGB ``[..., 3]`` in [0, 1] → CIELAB ``[..., 3]`` (L* in [0, 100]) under the D65 white point."""
    lin = srgb_to_linear(rgb.float())
    m = torch.tensor(_RGB2XYZ, dtype=lin.dtype, device=lin.device)
    xyz = lin @ m.T
    white = torch.tensor(_D65_XYZ, dtype=lin.dtype, device=lin.device)
    f = _lab_f(xyz / white)
    L = 116.0 * f[..., 1] - 16.0
    a = 500.0 * (f[..., 0] - f[..., 1])
    b = 200.0 * (f[..., 1] - f[..., 2])
    return torch.stack([L, a, b], dim=-1)


def voxel_positions(linear_index: torch.Tensor, spatial_shape: tuple[int, int, int]) -> torch.Tensor:
    """Linear voxel indices (into D·H·W) → normalised centres ``[..., 3]`` ordered (x, y, z)."""
    D, H, W = spatial_shape
    d = torch.div(linear_index, H * W, rounding_mode="floor")
    rem = linear_index - d * (H * W)
    h = torch.div(rem, W, rounding_mode="floor")
    w = rem - h * W
    return torch.stack([(2 * w + 1) / W - 1.0, (2 * h + 1) / H - 1.0, (2 * d + 1) / D - 1.0], dim=-1).float()


def lattice_proposals(K: int, batch: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """The documented fallback positions: the first K cell centres of a ``ceil(K^(1/3))³`` lattice,
    ``[B, K, 3]``."""
    k = max(1, math.ceil(K ** (1.0 / 3.0) - 1e-9))
    c = (2 * torch.arange(k, device=device, dtype=torch.float32) + 1) / k - 1.0
    zz, yy, xx = torch.meshgrid(c, c, c, indexing="ij")
    pts = torch.stack([xx, yy, zz], dim=-1).reshape(-1, 3)[:K]
    return pts.unsqueeze(0).expand(batch, K, 3).contiguous()


def _nearest(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Index ``[B, N]`` of the nearest of the centres ``b [B, K, F]`` (squared Euclidean) to each row of
    ``a [B, N, F]``: argmin over k of ``|b_k|² - 2 a·b_k`` (``|a|²`` does not change the argmin), one fused
    batched matmul plus a min reduction (lowest k on ties)."""
    return torch.baddbmm(b.pow(2).sum(-1).unsqueeze(1), a, b.transpose(1, 2), alpha=-2.0).min(-1).indices


def weighted_kmeans(
    feats: torch.Tensor,
    weights: torch.Tensor,
    K: int,
    *,
    iters: int,
    n_samp: int,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """K-means centres ``[B, K, F]`` of ``feats [B, N, F]``: sample ``n_samp`` points ∝ ``weights [B, N]``
    (with replacement), k-means++ seeding, then ``iters`` Lloyd iterations on the samples.

    Rows whose weights sum to 0 are sampled uniformly (their result is replaced by the caller's fallback).
    """
    B, N, F = feats.shape
    dev = feats.device
    w = weights.float()
    w = torch.where(w.sum(-1, keepdim=True) > 0, w, torch.ones_like(w))
    idx = torch.multinomial(w, n_samp, replacement=True, generator=generator)  # [B, n]
    S = torch.gather(feats, 1, idx.unsqueeze(-1).expand(B, n_samp, F))  # [B, n, F]
    # k-means++ seeding: first centre uniform, then ∝ squared distance to the nearest chosen centre
    # (inverse-CDF sampling with uniforms drawn up front; +1e-12 makes coincident points equally likely).
    # Feature-major samples St [B, F, n]: the distance to the new centre is one subtract-square-sum over F.
    St = S.transpose(1, 2).contiguous()
    C = torch.empty(B, K, F, device=dev, dtype=S.dtype)
    first = torch.randint(0, n_samp, (B,), device=dev, generator=generator)
    c = torch.gather(St, 2, first.view(B, 1, 1).expand(B, F, 1))  # [B, F, 1]
    C[:, 0] = c.squeeze(-1)
    d2 = (St - c).square_().sum(1)  # [B, n]
    u = torch.rand(K, B, 1, device=dev, generator=generator, dtype=S.dtype)
    cdf = torch.empty_like(d2)
    for k in range(1, K):
        torch.cumsum(d2 + 1e-12, -1, out=cdf)
        j = torch.searchsorted(cdf, u[k] * cdf[:, -1:]).clamp_(max=n_samp - 1)  # [B, 1]
        c = torch.gather(St, 2, j.unsqueeze(1).expand(B, F, 1))
        C[:, k] = c.squeeze(-1)
        torch.minimum(d2, (St - c).square_().sum(1), out=d2)
    # Lloyd iterations, vectorised over clusters and samples: one scatter-add of [samples, 1] per iteration
    # gives the per-cluster sums and counts.
    S1 = torch.cat([S, torch.ones(B, n_samp, 1, device=dev, dtype=S.dtype)], dim=-1)  # [B, n, F + 1]
    for _ in range(iters):
        a = _nearest(S, C)  # [B, n]
        acc = torch.zeros(B, K, F + 1, device=dev, dtype=S.dtype).scatter_add_(
            1, a.unsqueeze(-1).expand(-1, -1, F + 1), S1
        )
        cnt = acc[..., F:]
        C = torch.where(cnt > 0, acc[..., :F] / cnt.clamp_min(1), C)
    return C


def cluster_stats(
    pos: torch.Tensor, weights: torch.Tensor, assign: torch.Tensor, K: int, ridge: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weighted per-cluster position means ``[B, K, 3]``, covariances ``[B, K, 3, 3]`` (+ ridge·I) and total
    weights ``[B, K]`` from ``pos [B, N, 3]``, ``weights [B, N]`` and cluster ids ``assign [B, N]``."""
    B, N, _ = pos.shape
    w = weights.float()
    wsum = torch.zeros(B, K, device=pos.device).scatter_add_(1, assign, w)
    wp = w.unsqueeze(-1) * pos
    m1 = torch.zeros(B, K, 3, device=pos.device).scatter_add_(1, assign.unsqueeze(-1).expand(-1, -1, 3), wp)
    outer = (wp.unsqueeze(-1) * pos.unsqueeze(-2)).reshape(B, N, 9)
    m2 = torch.zeros(B, K, 9, device=pos.device).scatter_add_(
        1, assign.unsqueeze(-1).expand(-1, -1, 9), outer
    )
    denom = wsum.clamp_min(1e-12).unsqueeze(-1)
    mean = m1 / denom
    cov = (m2 / denom).reshape(B, K, 3, 3) - mean.unsqueeze(-1) * mean.unsqueeze(-2)
    cov = 0.5 * (cov + cov.transpose(-1, -2)) + ridge * torch.eye(3, device=pos.device)
    return mean, cov, wsum


def kmeans_proposals(
    pos: torch.Tensor,
    feats: torch.Tensor,
    weights: torch.Tensor,
    valid: torch.Tensor,
    K: int,
    *,
    iters: int = 5,
    n_samp: int = 2048,
    ridge: float = 1e-4,
    min_weight: float = 1e-3,
    fallback_var: float = 1.0,
    whiten: bool = True,
    generator: torch.Generator | None = None,
) -> Proposals:
    """K-means proposals of a batch of point sets (the core of both K-means priors).

    pos:     ``[B, N, 3]`` normalised positions (x, y, z) of the candidate voxels
    feats:   ``[B, N, F]`` clustering features (e.g. [L*, a*, b*, x, y, z])
    weights: ``[B, N]`` ≥ 0 sampling / mean weights (0 for padding)
    valid:   ``[B, N]`` bool, which rows are real voxels (padding is False): whitening statistics use these
    Returns :class:`Proposals` (see the module docstring for the fallbacks).
    """
    with torch.no_grad(), torch.autocast(pos.device.type, enabled=False):
        pos, feats = pos.float(), feats.float()
        B = pos.shape[0]
        vf = valid.float()
        w = weights.float() * vf
        if whiten:
            n = vf.sum(-1, keepdim=True).clamp_min(1).unsqueeze(-1)
            mu = (feats * vf.unsqueeze(-1)).sum(1, keepdim=True) / n
            var = ((feats - mu).pow(2) * vf.unsqueeze(-1)).sum(1, keepdim=True) / n
            feats = (feats - mu) / (var.sqrt() + 1e-9)
        feats = feats * vf.unsqueeze(-1)
        C = weighted_kmeans(feats, w, K, iters=iters, n_samp=n_samp, generator=generator)
        assign = _nearest(feats, C)  # [B, N]
        mean, cov, wsum = cluster_stats(pos, w, assign, K, ridge)
        # clusters without weight: the unweighted mean of the voxels assigned to them (e.g. black voxels), or
        # the sample's weighted centroid when no voxel is assigned; covariance fallback_var·I either way.
        eye = torch.eye(3, device=pos.device)
        empty_cluster = wsum <= 1e-12
        cnt_mean, _, cnt = cluster_stats(pos, vf, assign, K, 0.0)
        glob = (w.unsqueeze(-1) * pos).sum(1, keepdim=True) / w.sum(-1).clamp_min(1e-12)[:, None, None]
        alt = torch.where((cnt > 0).unsqueeze(-1), cnt_mean, glob.expand(-1, K, -1))
        mean = torch.where(empty_cluster.unsqueeze(-1), alt, mean)
        cov = torch.where(empty_cluster[..., None, None], fallback_var * eye, cov)
        # empty / nearly empty samples: the fixed lattice.
        empty_sample = (w.sum(-1) < min_weight)[:, None]
        mean = torch.where(empty_sample.unsqueeze(-1), lattice_proposals(K, B, pos.device), mean)
        cov = torch.where(empty_sample[..., None, None], fallback_var * eye, cov)
        return Proposals(kp=mean.contiguous(), cov=cov.contiguous())


def _check_volume(x: torch.Tensor, channels: int, name: str) -> None:
    if x.dim() != 5 or x.shape[1] != channels:
        raise ValueError(
            f"{name}: expected a voxel tensor [B, {channels}, D, H, W], got shape {tuple(x.shape)}"
        )


def _rgb_candidates(rgb: torch.Tensor, occ: torch.Tensor | None, nk: int) -> torch.Tensor:
    """Candidate voxels ``[B, N]`` of the RGB prior: the occupied ones (``occ > 0.5``) or, without ``occ``,
    every voxel that is not black plus, where fewer than ``nk`` are, the first black voxels in raster order
    up to ``nk`` (black voxels have L* = 0: they can only be kept as such fill, which enters the whitening
    statistics but carries no weight)."""
    B, _, N = rgb.shape
    if occ is not None:
        return occ.reshape(B, N) > 0.5
    lit = (rgb > 0).any(1)
    black = ~lit
    need = (nk - lit.sum(1, keepdim=True)).clamp_min(0)
    return lit | (black & (black.cumsum(1) <= need))


def _kept_voxels(
    rgb: torch.Tensor, cand: torch.Tensor, nk: int, *, compact: bool
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The kept set of the RGB prior: CIELAB ``lab [B, W, 3]``, linear voxel index ``idx [B, W]`` (N for
    padding) and score ``[B, W]`` (L*, −1 for padding / non-candidates), in raster order, ``W ≤ nk``.

    ``compact=True`` (CPU) converts only the candidates: they are gathered (raster order, per sample) into a
    padded ``[B, max count]`` layout first — one host sync for that width, free on a CPU. ``compact=False``
    (accelerators: no host sync in the training step) converts every voxel and scores non-candidates −1.
    Either way the top-N_keep by L* are kept (equal L*: lower raster index first — a stable sort, so the kept
    set does not depend on how a top-k kernel breaks ties), back in raster order so that the sampling does not
    depend on the ranking order (a translated scene then gives translated proposals). Both give the same
    kept voxels; inert rows (padding or non-candidates, zero weight) sit at the end or in between.
    """
    B, _, N = rgb.shape
    dev = rgb.device
    if compact:
        flat = cand.reshape(-1).nonzero().squeeze(1)  # [T], sample-major, raster order within a sample
        bi = torch.div(flat, N, rounding_mode="floor")
        vi = flat - bi * N
        cnt = torch.bincount(bi, minlength=B)  # [B]
        nc = max(1, int(cnt.max()))  # the padded width (the host sync)
        slot = torch.arange(flat.numel(), device=dev) - (cnt.cumsum(0) - cnt)[bi]
        lab_c = rgb_to_lab(rgb[bi, :, vi])  # [T, 3]
        lab = torch.zeros(B, nc, 3, device=dev)
        lab[bi, slot] = lab_c
        idx = torch.full((B, nc), N, dtype=torch.long, device=dev)
        idx[bi, slot] = vi
        score = torch.full((B, nc), -1.0, device=dev)
        score[bi, slot] = lab_c[:, 0]
    else:
        nc = N
        lab = rgb_to_lab(rgb.transpose(1, 2))  # [B, N, 3]
        idx = torch.arange(N, device=dev).expand(B, N)
        score = torch.where(cand, lab[..., 0], torch.full_like(lab[..., 0], -1.0))
    if nc > nk:
        rank = torch.sort(score, dim=1, descending=True, stable=True).indices[:, :nk]
        keep = torch.sort(rank, dim=1).values
        lab = torch.gather(lab, 1, keep.unsqueeze(-1).expand(B, nk, 3))
        idx = torch.gather(idx, 1, keep)
        score = torch.gather(score, 1, keep)
    return lab, idx, score


def kmeans_prior_rgb(
    x: torch.Tensor,
    occ: torch.Tensor | None,
    K: int,
    *,
    iters: int = 5,
    n_keep: int = 4000,
    n_samp: int = 2048,
    ridge: float = 1e-4,
    min_weight: float = 1e-3,
    fallback_var: float = 1.0,
    generator: torch.Generator | None = None,
    voxel_weight: torch.Tensor | None = None,
) -> Proposals:
    """Appearance-aware K-means prior of RGB voxels ``x [B, 3, D, H, W]``.

    ``voxel_weight [B, 1, D, H, W]`` ≥ 0 (optional) multiplies each kept voxel's L* weight (sampling, means
    and covariances); the kept set itself is still the top-N_keep by L*.

    ``occ [B, 1, D, H, W]`` (the O of RGBO) restricts the candidates to occupied voxels; without it every
    voxel
    is a candidate, which changes nothing for the lightness-weighted sampling (empty voxels are black: L* = 0,
    weight 0) but includes empty voxels in the whitening statistics if fewer than N_keep voxels are lit.
    """
    _check_volume(x, 3, "kmeans_prior_rgb: x")
    with torch.no_grad(), torch.autocast(x.device.type, enabled=False):
        B, _, D, H, W = x.shape
        N = D * H * W
        nk = min(n_keep, N)
        rgb = x.reshape(B, 3, N)
        cand = _rgb_candidates(rgb, occ, nk)  # [B, N] bool
        lab, idx, score = _kept_voxels(rgb, cand, nk, compact=x.device.type == "cpu")
        valid = score > -0.5  # padding rows are inert: zero weight, excluded from the whitening statistics
        pos = voxel_positions(idx.clamp(max=N - 1), (D, H, W))
        w = lab[..., 0].clamp_min(0.0) * valid
        if voxel_weight is not None:
            vw = voxel_weight.float().reshape(B, N)
            w = w * torch.gather(vw, 1, idx.clamp(max=N - 1)).clamp_min(0.0)
        feats = torch.cat([lab, pos], dim=-1)
        return kmeans_proposals(
            pos,
            feats,
            w,
            valid,
            K,
            iters=iters,
            n_samp=n_samp,
            ridge=ridge,
            min_weight=min_weight,
            fallback_var=fallback_var,
            whiten=True,
            generator=generator,
        )


def kmeans_prior_occ(
    x: torch.Tensor,
    K: int,
    *,
    iters: int = 5,
    n_keep: int = 4000,
    n_samp: int = 2048,
    ridge: float = 1e-4,
    min_weight: float = 1e-3,
    fallback_var: float = 1.0,
    generator: torch.Generator | None = None,
) -> Proposals:
    """Geometry-only K-means prior of occupancy voxels ``x [B, 1, D, H, W]`` (occupied where x > 0.5)."""
    _check_volume(x, 1, "kmeans_prior_occ: x")
    with torch.no_grad(), torch.autocast(x.device.type, enabled=False):
        B, _, D, H, W = x.shape
        N = D * H * W
        occ = x.reshape(B, N) > 0.5
        rnd = torch.rand(B, N, device=x.device, generator=generator)
        nk = min(n_keep, N)
        top, idx = torch.topk(occ.float() * 2.0 + rnd, nk, dim=1)  # occupied first, random among them
        idx, order = torch.sort(idx, dim=1)
        valid = torch.gather(top, 1, order) >= 2.0
        pos = voxel_positions(idx, (D, H, W))
        return kmeans_proposals(
            pos,
            pos,
            valid.float(),
            valid,
            K,
            iters=iters,
            n_samp=n_samp,
            ridge=ridge,
            min_weight=min_weight,
            fallback_var=fallback_var,
            whiten=False,
            generator=generator,
        )


class SSMPrior(nn.Module):
    """Spatial-softmax proposals, one per patch of a ``k × k × k`` tiling (K = k³) of the grid.

    ``raw=True``: the heatmap is the channel mean of the raw voxels ("SSM raw"); ``raw=False``: a small 3D CNN
    (shared by all patches, applied to each patch independently) predicts it ("SSM"). Each grid side must be
    split into k near-equal parts: patches are ``ceil(side / k)`` voxels, the last one along an axis may be
    shorter, and the padding that makes the sides multiples of k takes no part in the softmax (so 32³ with
    k = 3 tiles into 11 + 11 + 10 per axis). Output :class:`Proposals` with the softmax mean and covariance
    (+ ridge) per patch.
    """

    def __init__(self, in_channels: int, K: int, *, raw: bool, base_channels: int = 32, ridge: float = 1e-4):
        super().__init__()
        k = round(K ** (1.0 / 3.0))
        if k**3 != K:
            raise ValueError(f"SSMPrior: K must be a cube (k³ patches), got K={K}")
        self.k, self.K, self.raw, self.ridge, self.in_channels = k, K, raw, ridge, in_channels
        if not raw:
            c = base_channels
            self.net = nn.Sequential(
                ConvBlock(in_channels, c), ConvBlock(c, c), nn.Conv3d(c, 1, kernel_size=1)
            )

    def forward(self, x: torch.Tensor) -> Proposals:
        _check_volume(x, self.in_channels, "SSMPrior: x")
        B, C, D, H, W = x.shape
        k = self.k
        pd, ph, pw = -(-D // k), -(-H // k), -(-W // k)  # ceil: patch side per axis
        if min(D - (k - 1) * pd, H - (k - 1) * ph, W - (k - 1) * pw) <= 0:
            raise ValueError(f"SSMPrior: grid {(D, H, W)} is too small to tile into {k} patches per axis")
        pad = (0, k * pw - W, 0, k * ph - H, 0, k * pd - D)
        padded = any(pad)
        if padded:
            x = F.pad(x, pad)
        patches = x.reshape(B, C, k, pd, k, ph, k, pw).permute(0, 2, 4, 6, 1, 3, 5, 7)
        patches = patches.reshape(B * self.K, C, pd, ph, pw)
        if self.raw:
            heat = patches.float().mean(1)
        else:
            heat = self.net(patches).float().squeeze(1)
        with torch.autocast(x.device.type, enabled=False):
            heat = heat.reshape(B, self.K, -1).float()
            if padded:
                real = torch.zeros(k * pd, k * ph, k * pw, dtype=torch.bool, device=x.device)
                real[:D, :H, :W] = True
                real = real.reshape(k, pd, k, ph, k, pw).permute(0, 2, 4, 1, 3, 5).reshape(self.K, -1)
                heat = heat.masked_fill(~real, float("-inf"))
            prob = torch.softmax(heat, dim=-1)  # [B, K, P]
            dz = torch.arange(k * pd, device=x.device).reshape(k, pd)
            dy = torch.arange(k * ph, device=x.device).reshape(k, ph)
            dx = torch.arange(k * pw, device=x.device).reshape(k, pw)
            zi = dz[:, None, None, :, None, None].expand(k, k, k, pd, ph, pw)
            yi = dy[None, :, None, None, :, None].expand(k, k, k, pd, ph, pw)
            xi = dx[None, None, :, None, None, :].expand(k, k, k, pd, ph, pw)
            coords = (
                torch.stack([(2 * xi + 1) / W - 1.0, (2 * yi + 1) / H - 1.0, (2 * zi + 1) / D - 1.0], dim=-1)
                .reshape(self.K, pd * ph * pw, 3)
                .float()
            )
            mean = torch.einsum("bkp,kpc->bkc", prob, coords)
            diff = coords.unsqueeze(0) - mean.unsqueeze(2)  # [B, K, P, 3]
            cov = torch.einsum("bkp,bkpi,bkpj->bkij", prob, diff, diff) + self.ridge * torch.eye(
                3, device=x.device
            )
        return Proposals(kp=mean, cov=cov)
