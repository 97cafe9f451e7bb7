"""Loss terms of 3D-DLP-VC / 3D-DLP-V (each returned separately; weights from the config).

Reconstruction (summed over voxels and channels, averaged over the batch):
* RGB:  L_rec = Σ_u w(u) ‖x̂ − x‖² + λ_chroma Σ_u m(u) ‖Ĉ − C‖², with C = x − mean_c(x)·1 the chrominance
  and m the GROUND-TRUTH occupancy channel (never a colour threshold); w(u) = ``occupied_weight`` on
  occupied voxels, 1 elsewhere (the paper: 1 everywhere).
* Occupancy: positive-weighted BCE, α = (1 − f)/f with f the batch occupancy fraction, computed from
  log π_rec and log(1 − π_rec) (stable), plus λ_dice · soft Dice
  1 − (2⟨π, x⟩ + ε)/(‖π‖₁ + ‖x‖₁ + ε) per sample; or the MSE ablation Σ_u (π_rec − x)².
KL (per sample, summed over the M particles, averaged over the batch; masks are the sampled z_t):
  Σ z_t KL(Δz_p‖N(0, σ_off²)) + Σ z_t KL(z_s‖N(logit(glimpse_ratio), σ_s²)) + Σ KL(z_t‖Beta(a₀, b₀))
  + β_f [Σ z_t KL(z_f‖N(0, 1)) + KL(z_bg‖N(0, 1))].
  The DLP keypoint term L_KL^kp is omitted: with the K-means prior both of its sides are fixed (no-gradient)
  K-means outputs, i.e. a constant (the authors' code computes exactly such a constant).
Active particles: L_obj = (Σ_m z_t^m)².
Ownership overlap (``beta_overlap``, off in the paper): L_overlap = Σ_u [(Σ_m ᾱ_m)² − Σ_m ᾱ_m²] (``alpha``) or
its share Σ_u occ(u) (1 − Σ_m w_m²) on occupied voxels (``ownership``), averaged over the batch, from the
scattered sums Σ ᾱ and Σ ᾱ² (:func:`overlap_loss`).
Total: β_rec L_rec + β_KL L_KL + β_obj L_obj + β_overlap L_overlap.
"""

from __future__ import annotations

import torch

from dlp3d.core.models.common.kl import kl_beta, kl_gaussian, masked_sum

__all__ = ["chroma", "rgb_recon_loss", "occ_recon_loss", "overlap_loss", "soft_dice", "kl_terms"]


def chroma(x: torch.Tensor) -> torch.Tensor:
    """Chrominance C = x − Y·1 with Y the per-voxel channel mean; ``x [B, 3, ...]``."""
    return x - x.mean(1, keepdim=True)


def rgb_recon_loss(
    x_hat: torch.Tensor,
    x: torch.Tensor,
    occ: torch.Tensor | None,
    *,
    use_chroma: bool,
    lambda_chroma: float,
    occupied_weight: float = 1.0,
) -> dict[str, torch.Tensor]:
    """``{"mse", "chroma"}``: summed squared error and summed masked chroma error, each averaged over the
    batch.

    ``occ [B, 1, ...]`` is required when ``use_chroma`` (the chroma term needs the ground-truth occupancy) or
    ``occupied_weight != 1`` (the squared error of occupied voxels is multiplied by it).
    """
    x_hat, x = x_hat.float(), x.float()
    B = x.shape[0]
    se = (x_hat - x).pow(2)
    if occupied_weight != 1.0:
        if occ is None:
            raise ValueError("rgb_recon_loss: occupied_weight needs batch['occ'] [B, 1, D, H, W]")
        se = se * (1.0 + (occupied_weight - 1.0) * occ.float())
    mse = se.reshape(B, -1).sum(1).mean()
    out = {"mse": mse}
    if use_chroma:
        if occ is None:
            raise ValueError(
                "rgb_recon_loss: the chroma loss needs the ground-truth occupancy "
                "batch['occ'] [B, 1, D, H, W]"
            )
        err = (chroma(x_hat) - chroma(x)).pow(2) * occ.float()
        out["chroma"] = err.reshape(B, -1).sum(1).mean()
        out["rec"] = mse + lambda_chroma * out["chroma"]
    else:
        out["rec"] = mse
    return out


OWNERSHIP_EPS = 1e-2  # ε in the ownership form's (Σ ᾱ)² + ε: a voxel almost nobody paints costs ~nothing


def overlap_loss(
    sum_a: torch.Tensor,
    sum_a2: torch.Tensor,
    occ: torch.Tensor | None = None,
    form: str = "alpha",
) -> torch.Tensor:
    """L_overlap from ``sum_a [B, 1, ...]`` = Σ_m ᾱ_m and ``sum_a2 [B, 1, ...]`` = Σ_m ᾱ_m² per voxel, summed
    over voxels and averaged over the batch (≥ 0; clamped at 0 per voxel against rounding):

    * ``form="alpha"``: Σ_u [(Σ ᾱ)² − Σ ᾱ²] = Σ_u 2 Σ_{i<j} ᾱ_i ᾱ_j. It also falls when every particle dims.
    * ``form="ownership"``: Σ_u occ(u) [(Σ ᾱ)² − Σ ᾱ²] / [(Σ ᾱ)² + ε] = Σ_u occ(u) (1 − Σ_m w_m²) with w the
      normalised densities, on the ground-truth occupied voxels ``occ [B, 1, ...]`` only: scale-free, so it
      makes one particle own each voxel without rewarding fainter particles.
    """
    B = sum_a.shape[0]
    s2 = sum_a.float().pow(2)
    per_voxel = (s2 - sum_a2.float()).clamp(min=0.0)
    if form == "ownership":
        if occ is None:
            raise ValueError("overlap_loss: the ownership form needs batch['occ'] [B, 1, D, H, W]")
        per_voxel = occ.float() * per_voxel / (s2 + OWNERSHIP_EPS)
    elif form != "alpha":
        raise ValueError(f"overlap_loss: form must be 'alpha' or 'ownership', got {form!r}")
    return per_voxel.reshape(B, -1).sum(1).mean()


def soft_dice(prob: torch.Tensor, target: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Per-sample soft Dice loss ``[B]``: 1 − (2⟨π, x⟩ + ε)/(‖π‖₁ + ‖x‖₁ + ε)."""
    B = prob.shape[0]
    p, t = prob.float().reshape(B, -1), target.float().reshape(B, -1)
    return 1.0 - (2.0 * (p * t).sum(1) + eps) / (p.sum(1) + t.sum(1) + eps)


def occ_recon_loss(
    prob: torch.Tensor,
    log1m_prob: torch.Tensor,
    target: torch.Tensor,
    *,
    kind: str,
    lambda_dice: float,
    dice_eps: float,
) -> dict[str, torch.Tensor]:
    """Occupancy reconstruction terms. ``prob`` = π_rec, ``log1m_prob`` = log(1 − π_rec), ``target`` ∈ {0, 1};
    all ``[B, 1, ...]``. ``kind`` 'bce_dice' → {"wbce", "dice", "rec"}; 'mse' → {"mse", "rec"}."""
    B = target.shape[0]
    t = target.float()
    if kind == "mse":
        mse = (prob.float() - t).pow(2).reshape(B, -1).sum(1).mean()
        return {"mse": mse, "rec": mse}
    f = t.mean().clamp(1e-6, 1.0 - 1e-6)
    alpha = (1.0 - f) / f
    log1m = log1m_prob.float().clamp(max=-1e-7)
    log_p = torch.log(-torch.expm1(log1m))  # log π, stable from log(1 − π)
    bce = -(alpha * t * log_p + (1.0 - t) * log1m)
    wbce = bce.reshape(B, -1).sum(1).mean()
    dice = soft_dice(prob, t, dice_eps).mean()
    return {"wbce": wbce, "dice": dice, "rec": wbce + lambda_dice * dice, "pos_weight": alpha.detach()}


def kl_terms(
    *,
    offset_mu: torch.Tensor,
    offset_logvar: torch.Tensor,
    scale_mu: torch.Tensor,
    scale_logvar: torch.Tensor,
    t_a: torch.Tensor,
    t_b: torch.Tensor,
    z_t: torch.Tensor,
    f_mu: torch.Tensor,
    f_logvar: torch.Tensor,
    bg_mu: torch.Tensor,
    bg_logvar: torch.Tensor,
    offset_prior_std: float,
    scale_prior_mu: float,
    scale_prior_std: float,
    transparency_prior: tuple[float, float],
) -> dict[str, torch.Tensor]:
    """Each KL term averaged over the batch (particle terms summed over M, masked by ``z_t [B, M]``)."""
    z_t = z_t.float()
    kl_off = masked_sum(kl_gaussian(offset_mu, offset_logvar, 0.0, offset_prior_std), z_t).mean()
    kl_scale = masked_sum(kl_gaussian(scale_mu, scale_logvar, scale_prior_mu, scale_prior_std), z_t).mean()
    kl_t = kl_beta(t_a, t_b, *transparency_prior).sum(-1).mean()
    kl_f = masked_sum(kl_gaussian(f_mu, f_logvar, 0.0, 1.0), z_t).mean()
    kl_bg = kl_gaussian(bg_mu, bg_logvar, 0.0, 1.0).mean()
    return {"kl_offset": kl_off, "kl_scale": kl_scale, "kl_t": kl_t, "kl_f": kl_f, "kl_bg": kl_bg}
