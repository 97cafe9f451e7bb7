"""ELBO terms of 2D-DLP and 3D-DLP-D, each returned separately (paper appendix, 3D-DLP-D loss).

    L = β_rec (L_rgb + λ_D L_D) + β_KL L_KL + β_obj (Σ_m z_t^m)²

    L_KL = KL_kp + Σ_m z_t^m [KL(Δz_p) + KL(z_s) + KL(z_c)] + Σ_m KL(z_t)
           + β_f [Σ_m z_t^m Σ_branches KL(z_f^branch) + Σ_branches KL(z_bg^branch)]

Reductions: every term is summed over pixels/channels/particles/latent dimensions and averaged over the batch
(the DLP convention, which fixes the balance between the reconstruction and the KL weights).

- ``L_rgb``  Σ (x_rgb − x̂_rgb)²; ``L_D``  Σ valid · (x_D − x̂_D)² (the batch's ``valid`` mask when present;
  the dataset already maps invalid depth to the far plane, 1).
- ``KL_kp``  the keypoint Chamfer-KL between the M posterior positions N(z_p, σ²_Δ) (stop-gradient) and the K
  SSM proposals N(z̄_k, v_k): Σ_m min_k KL + Σ_k min_m KL. It is the term that trains the prior CNN to propose
  where the particles go; the posterior itself is regularised by the offset KL. ``kp_prior="fixed"``
  (default): v_k = offset_prior_std², the SSM variances are used only to select the particles.
  ``kp_prior="ssm"``: v_k = SSM variance + kp_prior_var_min — this lets the prior shrink the KL by flattening
  its heatmaps (bimodal, maximal variance), which made the proposals, and hence the selection, uninformative
  in our cpu-preset run (particles settled on fixed patches at the table edge).
- Priors: Δz_p ~ N(0, offset_prior_std²), z_s (logit) ~ N(logit(glimpse_ratio), scale_prior_std²),
  z_c ~ N(0, depth_prior_std²), z_t ~ Beta(transparency_prior), z_f, z_bg ~ N(0, feature_prior_std²).
"""

from __future__ import annotations

import torch

from dlp3d.core.models.common.kl import kl_beta, kl_gaussian

from .config import ImageDLPConfig

__all__ = ["chamfer_kl", "image_dlp_losses"]


def chamfer_kl(
    mu_q: torch.Tensor, var_q: torch.Tensor, mu_p: torch.Tensor, var_p: torch.Tensor
) -> torch.Tensor:
    """Chamfer-KL ``[B]`` between point sets of diagonal Gaussians: q ``[B, M, d]`` and p ``[B, K, d]``.

    D[b, m, k] = KL(N(mu_q, var_q) || N(mu_p, var_p)); returns Σ_m min_k D + Σ_k min_m D.
    """
    mq, vq = mu_q[:, :, None], var_q[:, :, None]
    mp, vp = mu_p[:, None], var_p[:, None]
    d = 0.5 * (vq / vp + (mq - mp) ** 2 / vp - 1.0 + torch.log(vp) - torch.log(vq)).sum(-1)  # [B, M, K]
    return d.min(2).values.sum(1) + d.min(1).values.sum(1)


def image_dlp_losses(
    cfg: ImageDLPConfig,
    x: torch.Tensor,
    out: dict,
    depth_valid: torch.Tensor | None = None,
    depth_weight: float = 1.0,
) -> dict[str, torch.Tensor]:
    """All loss terms. x ``[B, C, H, W]`` the model's target (RGB, or RGB + normalised depth); ``out`` the
    model's forward dict; depth_valid ``[B, 1, H, W]`` bool or None."""
    rec = out["recon"].float()
    x = x.float()
    b = x.shape[0]
    terms: dict[str, torch.Tensor] = {}
    terms["rec_rgb"] = ((rec[:, :3] - x[:, :3]) ** 2).sum((1, 2, 3)).mean()
    has_depth = x.shape[1] == 4
    if has_depth:
        err = (rec[:, 3:4] - x[:, 3:4]) ** 2
        if depth_valid is not None:
            err = err * depth_valid.to(err.dtype)
        terms["rec_depth"] = err.sum((1, 2, 3)).mean()

    z_t = out["z_t"].float()  # [B, M]
    # keypoint Chamfer-KL (trains the prior)
    if cfg.kp_prior == "ssm":
        kp_var = out["proposal_var"].float() + cfg.kp_prior_var_min
    else:
        kp_var = torch.full_like(out["proposals"], cfg.offset_prior_std**2, dtype=torch.float32)
    terms["kl_kp"] = chamfer_kl(
        out["z_p_mu"].detach().float(),
        out["offset_logvar"].detach().float().exp(),
        out["proposals"].float(),
        kp_var,
    ).mean()
    kl_off = kl_gaussian(out["offset_mu"], out["offset_logvar"], 0.0, cfg.offset_prior_std)  # [B, M]
    kl_scale = kl_gaussian(out["scale_mu"], out["scale_logvar"], cfg.scale_prior_mu, cfg.scale_prior_std)
    kl_depth = kl_gaussian(out["z_c_mu"][..., None], out["z_c_logvar"][..., None], 0.0, cfg.depth_prior_std)
    terms["kl_offset"] = (z_t * kl_off).sum(1).mean()
    terms["kl_scale"] = (z_t * kl_scale).sum(1).mean()
    terms["kl_depth"] = (z_t * kl_depth).sum(1).mean()
    pa, pb = cfg.transparency_prior
    terms["kl_transparency"] = kl_beta(out["t_a"], out["t_b"], pa, pb).sum(1).mean()
    kl_t = terms["kl_transparency"]
    if not cfg.transparency_warmup_kl and out.get("in_warmup") is not None:
        kl_t = torch.where(out["in_warmup"], torch.zeros_like(kl_t), kl_t)  # logged unmasked
    feat_kl = []
    for name, (mu, logvar) in out["feature_posteriors"].items():
        t = (z_t * kl_gaussian(mu, logvar, 0.0, cfg.feature_prior_std)).sum(1).mean()
        terms[f"kl_f_{name}"] = t
        feat_kl.append(t)
    for name, (mu, logvar) in out["bg_posteriors"].items():
        t = kl_gaussian(mu, logvar, 0.0, cfg.feature_prior_std).mean()
        terms[f"kl_bg_{name}"] = t
        feat_kl.append(t)
    terms["obj"] = (z_t.sum(1) ** 2).mean()

    rec_total = terms["rec_rgb"] + (depth_weight * terms["rec_depth"] if has_depth else 0.0)
    kl_total = (
        terms["kl_kp"]
        + terms["kl_offset"]
        + terms["kl_scale"]
        + terms["kl_depth"]
        + kl_t
        + cfg.beta_f * torch.stack(feat_kl).sum()
    )
    terms["kl"] = kl_total
    terms["loss"] = cfg.beta_rec * rec_total + cfg.beta_kl * kl_total + cfg.beta_obj * terms["obj"]
    assert terms["loss"].shape == () and b > 0
    return terms
