"""3D-DLP-VC (RGB voxels) and 3D-DLP-V (occupancy voxels): :class:`DLP3DVoxel`.

Pipeline (paper, method section and appendix):
1. prior → K proposals ``kp [B, K, 3]`` with covariances (K-means, or the SSM ablation priors);
2. attribute encoder on a glimpse (side ``glimpse_ratio``) at every proposal → offset, scale, transparency;
   the M most confident proposals (smallest trace of the proposal covariance + offset variance) are kept;
   z_p = kp + Δz_p;
3. appearance encoder on a second glimpse at (z_p, sigmoid(z_s)) → z̄_f; background encoder on the volume with
   the boxes of particles with z_t > ``bg_mask_threshold`` masked out → z̄_bg;
4. interaction transformer → residual posteriors: z_f = z̄_f + Δz_f, z_bg = z̄_bg + Δz_bg;
5. particle decoder → canonical P³ patches, placed with the compact-support window STN; background decoder at
   the true grid resolution; compositing (:mod:`.compositing`).

Sampling (reparameterised) happens in training mode; eval mode uses the posterior means (Beta mean for z_t),
and the K-means prior then draws from a fixed-seed generator (``eval_prior_seed``), so ``encode`` is a
deterministic function of the input.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from dlp3d.core.models.base import ReconOutput
from dlp3d.core.models.common.blocks import beta_from_logit, logit, reparameterize, sample_beta
from dlp3d.core.models.common.selection import select_spread
from dlp3d.core.models.voxel.compositing import (
    composite_occ_from_logsum,
    composite_rgb_from_sums,
    log1m_clamped,
)
from dlp3d.core.models.voxel.config import DLP3DVoxelConfig
from dlp3d.core.models.voxel.decoder import BackgroundDecoder, ParticleDecoder
from dlp3d.core.models.voxel.diagnostics import label_diagnostics
from dlp3d.core.models.voxel.encoder import AttributeHead, GlimpseCNN, InteractionEncoder, VolumeCNN
from dlp3d.core.models.voxel.losses import kl_terms, occ_recon_loss, overlap_loss, rgb_recon_loss
from dlp3d.core.models.voxel.priors import Proposals, SSMPrior, kmeans_prior_occ, kmeans_prior_rgb
from dlp3d.core.models.voxel.stn import box_mask, extract_glimpses, place_windows, scatter_windows
from dlp3d.core.particles import Particles

__all__ = ["DLP3DVoxel"]

EVAL_PRIOR_SEED = 0  # seed of the K-means prior's sampling in eval mode (deterministic encode)


class DLP3DVoxel(nn.Module):
    """The voxel particle model. ``spatial_shape`` = (D, H, W) of the grids it is built for."""

    def __init__(self, cfg: DLP3DVoxelConfig, spatial_shape: tuple[int, int, int]):
        super().__init__()
        cfg.validate()
        if len(spatial_shape) != 3 or min(spatial_shape) < 2:
            raise ValueError(
                f"DLP3DVoxel: spatial_shape must be (D, H, W) with sides >= 2, got {spatial_shape}"
            )
        self.cfg = cfg
        self.spatial_shape = tuple(int(s) for s in spatial_shape)
        self.in_channels = cfg.in_channels
        self.g = cfg.glimpse_size(self.spatial_shape)
        C, b, h = self.in_channels, cfg.base_channels, cfg.hidden_dim
        occ_init = cfg.occ_bias_init if cfg.variant == "occ" else None
        if cfg.prior == "ssm":
            self.ssm = SSMPrior(C, cfg.n_proposals, raw=False, base_channels=b, ridge=cfg.kmeans_ridge)
        elif cfg.prior == "ssm-raw":
            self.ssm = SSMPrior(C, cfg.n_proposals, raw=True, ridge=cfg.kmeans_ridge)
        else:
            self.ssm = None
        self.attr_cnn = GlimpseCNN(C, self.g, b, cfg.fg_mults, h, cfg.glimpse_stem_stride)
        logvar_init = None
        if cfg.posterior_init == "prior":
            logvar_init = (2.0 * math.log(cfg.offset_prior_std), 2.0 * math.log(cfg.scale_prior_std))
        self.attr_head = AttributeHead(h, h, cfg.glimpse_ratio, logvar_init)
        self.app_cnn = GlimpseCNN(C, self.g, b, cfg.fg_mults, h, cfg.glimpse_stem_stride)
        self.app_head = nn.Linear(h, cfg.d_obj)
        self.bg_enc = VolumeCNN(C, self.spatial_shape, b, cfg.bg_mults, h, cfg.d_bg)
        self.interaction = InteractionEncoder(
            cfg.d_obj, cfg.d_bg, h, cfg.interaction_layers, cfg.interaction_heads
        )
        patch_ch = 4 if cfg.variant == "rgb" else 1
        alpha_init = cfg.alpha_bias_init if cfg.variant == "rgb" else None
        self.particle_dec = ParticleDecoder(
            cfg.d_obj, patch_ch, cfg.patch_size, b, cfg.fg_mults, h, occ_init, alpha_init
        )
        self.bg_dec = BackgroundDecoder(cfg.d_bg, C, self.spatial_shape, b, cfg.bg_mults, h, occ_init)
        if cfg.bg_out_init_std is not None:
            with torch.no_grad():
                self.bg_dec.out_conv.weight.normal_(0.0, cfg.bg_out_init_std)
                if occ_init is None:
                    self.bg_dec.out_conv.bias.zero_()
        # training forward passes seen (persistent, so a resumed run continues the warm-up exactly)
        self.register_buffer("train_steps", torch.zeros((), dtype=torch.long))

    # ------------------------------------------------------------------ input checks
    def _check(self, x: Any, name: str, channels: int) -> torch.Tensor:
        want = f"[B, {channels}, {', '.join(map(str, self.spatial_shape))}]"
        if not torch.is_tensor(x):
            raise ValueError(f"{name}: expected a tensor {want}, got {type(x).__name__}")
        if x.dim() != 5 or x.shape[1] != channels or tuple(x.shape[2:]) != self.spatial_shape:
            raise ValueError(
                f"{name}: expected shape {want} ({'RGB' if channels == 3 else 'occupancy'} voxels, layout "
                f"[B, C, D, H, W]), got {tuple(x.shape)}"
            )
        # one cheap reduction first: a finite sum means every voxel is finite (a huge-but-finite grid whose
        # sum overflows falls through to the element-wise test)
        if not torch.isfinite(x.sum()) and not torch.isfinite(x).all():
            raise ValueError(f"{name}: contains NaN or inf voxels")
        return x.float()

    def _inputs(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor | None]:
        if not isinstance(batch, dict) or "x" not in batch:
            raise ValueError("batch: expected a dict with 'x' [B, C, D, H, W] (and 'occ' [B, 1, D, H, W])")
        x = self._check(batch["x"], "batch['x']", self.in_channels)
        occ = batch.get("occ")
        if occ is not None:
            occ = self._check(occ, "batch['occ']", 1)
        return x, occ

    # ------------------------------------------------------------------ prior / encoder
    def prior(self, x: torch.Tensor, occ: torch.Tensor | None = None) -> Proposals:
        """K proposals for ``x`` (see :mod:`.priors`)."""
        cfg = self.cfg
        if self.ssm is not None:
            return self.ssm(x)
        gen = None
        if not self.training:
            gen = torch.Generator(device=x.device)
            gen.manual_seed(EVAL_PRIOR_SEED)
        kw = dict(
            iters=cfg.kmeans_iters,
            n_keep=cfg.kmeans_keep,
            n_samp=cfg.kmeans_samples,
            ridge=cfg.kmeans_ridge,
            min_weight=cfg.kmeans_min_weight,
            fallback_var=cfg.fallback_var,
            generator=gen,
        )
        if cfg.variant == "rgb":
            if cfg.prior_residual_floor is not None:
                kw["voxel_weight"] = self.background_residual(x) + cfg.prior_residual_floor
            return kmeans_prior_rgb(x, occ, cfg.n_proposals, **kw)
        return kmeans_prior_occ(x, cfg.n_proposals, **kw)

    @torch.no_grad()
    def background_residual(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, 1, D, H, W]``: Σ_c (x − c_bg)², the squared colour residual of ``x [B, 3, D, H, W]`` against
        the static background's learned colour volume (z_bg ≡ 0), without gradients."""
        z0 = x.new_zeros(1, self.cfg.d_bg)
        bg = torch.sigmoid(self._background(z0).float())
        return (x.float() - bg).pow(2).sum(1, keepdim=True)

    def _background(self, z_bg: torch.Tensor) -> torch.Tensor:
        """Background logits ``[B, C, D, H, W]`` of ``z_bg [B, d_bg]``; with ``bg_profile='height'`` the mean
        over the horizontal axes (H, W), the same in every column of a height layer."""
        bg = self.bg_dec(z_bg)
        if self.cfg.bg_profile == "height":
            bg = bg.mean(dim=(-2, -1), keepdim=True).expand_as(bg)
        return bg

    def _place_scale(self, z_s: torch.Tensor) -> torch.Tensor:
        """Half-extent used for glimpses and placement: sigmoid(z_s) clamped to [1e-3, max_scale]."""
        return torch.sigmoid(z_s.float()).clamp(1e-3, self.cfg.max_scale)

    def _encode(self, x: torch.Tensor, occ: torch.Tensor | None) -> dict[str, Any]:
        cfg = self.cfg
        sample = self.training
        B, M, K = x.shape[0], cfg.n_particles, cfg.n_proposals
        prop = self.prior(x, occ)
        kp = prop.kp.float()
        g0 = extract_glimpses(x, kp, cfg.glimpse_ratio, self.g)  # [B, K, C, g, g, g]
        att = self.attr_head(self.attr_cnn(g0.flatten(0, 1)))
        att = {k: v.reshape(B, K, *v.shape[1:]) for k, v in att.items()}
        # select the M most confident proposals: proposal covariance trace + offset variance
        with torch.no_grad():
            score = prop.cov.diagonal(dim1=-2, dim2=-1).sum(-1)
            if cfg.selection_offset_weight:
                score = score + cfg.selection_offset_weight * att["offset_logvar"].exp().sum(-1)
            idx = select_spread(score, kp, M, cfg.selection_min_distance)  # [B, M]

        def pick(t: torch.Tensor) -> torch.Tensor:
            return torch.gather(t, 1, idx.reshape(B, M, *([1] * (t.dim() - 2))).expand(B, M, *t.shape[2:]))

        att = {k: pick(v) for k, v in att.items()}
        kp_sel = pick(kp)
        delta = reparameterize(att["offset_mu"], att["offset_logvar"], sample)
        z_p = kp_sel + delta
        z_s = reparameterize(att["scale_mu"], att["scale_logvar"], sample)
        t_a, t_b = beta_from_logit(att["t_logit"])
        z_t = sample_beta(t_a, t_b, sample)
        in_warmup = None
        if self.training and cfg.transparency_warmup > 0:  # warm-up: every particle on (no host sync)
            in_warmup = self.train_steps < cfg.transparency_warmup
            z_t = torch.where(in_warmup, torch.ones_like(z_t), z_t)
        s = self._place_scale(z_s)
        g1 = extract_glimpses(x, z_p, s, self.g)  # [B, M, C, g, g, g]
        f_bar = self.app_head(self.app_cnn(g1.flatten(0, 1))).float().reshape(B, M, cfg.d_obj)
        if cfg.static_background:
            bg_bar = f_bar.new_zeros(B, cfg.d_bg)
        else:
            mask = box_mask(z_p, s, z_t > cfg.bg_mask_threshold, self.spatial_shape, cfg.max_scale)
            bg_bar = self.bg_enc(x * (1.0 - mask)).float()
        f_res, f_logvar, bg_res, bg_logvar = self.interaction(z_p, z_s, z_t, f_bar, bg_bar)
        f_mu, bg_mu = f_bar + f_res, bg_bar + bg_res
        z_f = reparameterize(f_mu, f_logvar, sample)
        if cfg.static_background:  # z_bg ≡ 0 exactly (its KL to N(0, 1) is then 0)
            bg_mu, bg_logvar = torch.zeros_like(bg_mu), torch.zeros_like(bg_logvar)
            z_bg = torch.zeros_like(bg_mu)
        else:
            z_bg = reparameterize(bg_mu, bg_logvar, sample)
        particles = Particles(z_p=z_p, z_s=z_s, z_t=z_t, z_f=z_f, z_bg=z_bg, proposals=kp)
        return {
            "particles": particles,
            "proposal_cov": prop.cov,
            "selected": idx,
            "offset_mu": att["offset_mu"],
            "offset_logvar": att["offset_logvar"],
            "scale_mu": att["scale_mu"],
            "scale_logvar": att["scale_logvar"],
            "t_a": t_a,
            "t_b": t_b,
            "in_warmup": in_warmup,
            "f_mu": f_mu,
            "f_logvar": f_logvar,
            "bg_mu": bg_mu,
            "bg_logvar": bg_logvar,
        }

    # ------------------------------------------------------------------ decoder
    def bg_factor(self) -> torch.Tensor | None:
        """r ∈ [0, 1], the factor on the background's colour / occupancy under the foreground-first schedule
        (0 for ``bg_warmup`` passes, then a linear ramp over ``bg_ramp``), from the persistent pass counter so
        a resumed run continues it exactly; None when the schedule is off or over (r = 1)."""
        cfg = self.cfg
        if cfg.bg_warmup == 0 and cfg.bg_ramp == 0:
            return None
        t = self.train_steps.float() - cfg.bg_warmup
        r = (t + 1.0) / (cfg.bg_ramp + 1.0) if cfg.bg_ramp > 0 else (t >= 0).float()
        return r.clamp(0.0, 1.0)

    def _decode(self, p: Particles, per_particle: bool) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        r = self.bg_factor()
        B, M = p.z_t.shape
        P = cfg.patch_size
        logits = self.particle_dec(p.z_f.reshape(B * M, -1)).reshape(B, M, -1, P, P, P)
        bg = self._background(p.z_bg)
        with torch.autocast(p.z_p.device.type, enabled=False):
            logits, bg = logits.float(), bg.float()
            z_t = p.z_t.float()
            s = self._place_scale(p.z_s)
            placed = place_windows(torch.sigmoid(logits), p.z_p.float(), s, self.spatial_shape, cfg.max_scale)
            v = placed.values  # [B, M, Cp, Nw]
            gate = z_t[:, :, None, None]
            out: dict[str, torch.Tensor] = {"patch_logits": logits}
            if cfg.variant == "rgb":
                # split (not two slices): its backward is one cat, a slice's is a zero-filled full-size copy
                alpha, rgb = v.split([1, v.shape[2] - 1], dim=2)
                a_bar = gate * alpha
                chans = [a_bar, a_bar * rgb]
                if cfg.beta_overlap > 0:  # Σ ᾱ, Σ ᾱ² with z_t detached: two more channels, for L_overlap
                    a_ov = gate.detach() * alpha
                    chans += [a_ov, a_ov * a_ov]
                sums = scatter_windows(torch.cat(chans, dim=2), placed.index, self.spatial_shape)
                if cfg.beta_overlap > 0:
                    out.update(overlap_sum=sums[:, 4:5], overlap_sum_sq=sums[:, 5:6])
                    sums = sums[:, :4]
                bg_rgb = torch.sigmoid(bg)
                if r is not None:
                    bg_rgb = r * bg_rgb
                recon, m_bg = composite_rgb_from_sums(
                    sums[:, :1], sums[:, 1:], bg_rgb, scale_objects=cfg.composite == "paper"
                )
                out.update(recon=recon, bg_mask=m_bg, bg=bg_rgb, fg_cover=sums[:, :1])
                if per_particle:
                    full = scatter_windows(
                        torch.cat([a_bar, rgb], dim=2),
                        placed.index,
                        self.spatial_shape,
                        per_particle=True,
                    )  # [B, M, 4, D, H, W]
                    w = full[:, :, 0] / (sums[:, :1] + 1e-9)
                    out["masks"] = (1.0 - m_bg) * w
                    out["particle_rgb"] = full[:, :, 1:]
            else:
                vals = log1m_clamped(gate * v)  # log(1 − z_t π_m)
                if cfg.beta_overlap > 0:  # Σ z_t π, Σ (z_t π)² (z_t detached): two more channels
                    pv = gate.detach() * v
                    vals = torch.cat([vals, pv, pv * pv], dim=2)
                sums = scatter_windows(vals, placed.index, self.spatial_shape)
                logsum = sums[:, :1]
                if cfg.beta_overlap > 0:
                    out.update(overlap_sum=sums[:, 1:2], overlap_sum_sq=sums[:, 2:3])
                recon, log1m_rec = composite_occ_from_logsum(logsum, bg, bg_factor=r)
                bg_prob = torch.sigmoid(bg) if r is None else r * torch.sigmoid(bg)
                out.update(
                    recon=recon,
                    log1m_recon=log1m_rec,
                    bg_mask=bg_prob,
                    bg_logits=bg,
                    fg_cover=-torch.expm1(logsum),
                )
                if per_particle:
                    out["masks"] = scatter_windows(
                        gate * v, placed.index, self.spatial_shape, per_particle=True
                    )[:, :, 0]
            return out

    # ------------------------------------------------------------------ protocol
    def forward(self, batch: dict) -> dict[str, Any]:
        """Training forward: posterior, decoded reconstruction ``out['recon']`` and everything the loss
        needs."""
        x, occ = self._inputs(batch)
        enc = self._encode(x, occ)
        dec = self._decode(enc["particles"], per_particle=False)
        if self.training:
            self.train_steps += 1
        return {**enc, **dec}

    def loss(self, batch: dict, out: dict[str, Any]) -> dict[str, torch.Tensor]:
        """Every term separately plus the weighted total ``loss`` (see :mod:`.losses`)."""
        cfg = self.cfg
        x, occ = self._inputs(batch)
        with torch.autocast(x.device.type, enabled=False):
            target = occ  # the ground-truth occupancy (occ: the input itself when not given)
            if cfg.variant == "rgb":
                terms = rgb_recon_loss(
                    out["recon"],
                    x,
                    occ,
                    use_chroma=cfg.chroma,
                    lambda_chroma=cfg.lambda_chroma,
                    occupied_weight=cfg.occupied_weight,
                )
            else:
                if target is None:
                    target = (x > 0.5).float()
                terms = occ_recon_loss(
                    out["recon"],
                    out["log1m_recon"],
                    target,
                    kind=cfg.occ_loss,
                    lambda_dice=cfg.lambda_dice,
                    dice_eps=cfg.dice_eps,
                )
            p: Particles = out["particles"]
            kls = kl_terms(
                offset_mu=out["offset_mu"],
                offset_logvar=out["offset_logvar"],
                scale_mu=out["scale_mu"],
                scale_logvar=out["scale_logvar"],
                t_a=out["t_a"],
                t_b=out["t_b"],
                z_t=p.z_t,
                f_mu=out["f_mu"],
                f_logvar=out["f_logvar"],
                bg_mu=out["bg_mu"],
                bg_logvar=out["bg_logvar"],
                offset_prior_std=cfg.offset_prior_std,
                scale_prior_mu=logit(cfg.glimpse_ratio),
                scale_prior_std=cfg.scale_prior_std,
                transparency_prior=cfg.transparency_prior,
            )
            kl_t = kls["kl_t"]
            if not cfg.transparency_warmup_kl and out.get("in_warmup") is not None:
                kl_t = torch.where(out["in_warmup"], torch.zeros_like(kl_t), kl_t)  # logged unmasked
            kl = (
                kls["kl_offset"]
                + kls["kl_scale"]
                + kl_t
                + cfg.beta_f * kls["kl_f"]
                + cfg.kl_bg_weight * kls["kl_bg"]
            )
            obj = p.z_t.float().sum(-1).pow(2).mean()
            total = cfg.beta_rec * terms["rec"] + cfg.beta_kl * kl + cfg.beta_obj * obj
            extra: dict[str, torch.Tensor] = {}
            if cfg.beta_overlap > 0:
                extra["overlap"] = overlap_loss(
                    out["overlap_sum"], out["overlap_sum_sq"], target, cfg.overlap_form
                )
                total = total + cfg.beta_overlap * extra["overlap"]
            return {
                "loss": total,
                **terms,
                "kl": kl,
                **kls,
                "obj": obj,
                **extra,
                "active": p.z_t.detach().float().sum(-1).mean(),
            }

    def diagnostics(
        self, batch: dict, out: dict[str, Any], groups: dict[str, list[int] | None] | None = None
    ) -> dict[str, float]:
        """Per-label diagnostics of a forward output (:mod:`.diagnostics`); ``{}`` when the batch has no
        instance labels. The trainer logs them with every train row."""
        labels = batch.get("labels") if isinstance(batch, dict) else None
        if labels is None or labels.shape[1:] != self.spatial_shape:
            return {}
        return label_diagnostics(out, labels, groups, box_side=self._place_scale(out["particles"].z_s))

    @torch.no_grad()
    def encode(self, x: torch.Tensor, occ: torch.Tensor | None = None) -> Particles:
        """Particles of ``x [B, C, D, H, W]`` (posterior means in eval mode). ``occ`` optionally
        restricts the RGB
        prior's candidates to ground-truth-occupied voxels."""
        x = self._check(x, "x", self.in_channels)
        if occ is not None:
            occ = self._check(occ, "occ", 1)
        return self._encode(x, occ)["particles"]

    @torch.no_grad()
    def decode(self, particles: Particles, per_particle: bool = True) -> dict[str, torch.Tensor]:
        """Decodes particles: ``recon`` ``[B, C, D, H, W]``, ``masks [B, M, D, H, W]`` (each particle's
        share of the
        reconstruction; occupancy: z_t·π_m), ``bg_mask [B, 1, D, H, W]``, ``bg`` (background colour) and,
        for RGB,
        ``particle_rgb [B, M, 3, D, H, W]``."""
        if particles.dims != 3:
            raise ValueError(
                f"decode: voxel particles need d = 3, got z_p of shape {tuple(particles.z_p.shape)}"
            )
        if particles.z_f.shape[-1] != self.cfg.d_obj or particles.z_bg.shape[-1] != self.cfg.d_bg:
            raise ValueError(
                f"decode: expected z_f [..., {self.cfg.d_obj}] and z_bg [..., {self.cfg.d_bg}], got "
                f"{tuple(particles.z_f.shape)} and {tuple(particles.z_bg.shape)}"
            )
        return self._decode(particles, per_particle=per_particle)

    @torch.no_grad()
    def reconstruct(self, batch: dict) -> ReconOutput:
        """Evaluation output (call under ``model.eval()``)."""
        x, occ = self._inputs(batch)
        p = self._encode(x, occ)["particles"]
        dec = self._decode(p, per_particle=True)
        return ReconOutput(
            recon=dec["recon"].clamp(0.0, 1.0),
            entity_masks=dec["masks"].clamp(0.0, 1.0),
            bg_mask=dec["bg_mask"].clamp(0.0, 1.0),
            keypoints=p.z_p,
            scales=2.0 * self._place_scale(p.z_s),
            presence=p.z_t,
        )
