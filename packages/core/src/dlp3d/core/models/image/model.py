"""2D-DLP (DLPv3-style, RGB) and 3D-DLP-D (RGB-D) as ``nn.Module``s following the model protocol.

Pipeline (paper appendix, 3D-DLP-D; policy-notes "2D DLP (DLPv3)"):

1. prior: patch-wise CNN + spatial softmax → K proposals z̄_p ``[B, K, 2]`` with variances;
2. attribute encoder on the K glimpses (side glimpse_ratio · image) at the proposals → offset Δz_p, scale
   z_s, transparency z_t; keep the M most certain (proposal var + offset var); z_p = z̄_p + Δz_p;
3. appearance encoder(s) on glimpses at (z_p, z_s) → z̄_f; masked background encoder(s) → z̄_bg;
4. interaction encoder (transformer over particles + background + global token) → z_c, Δz_f, Δz_bg;
   z_f = z̄_f + Δz_f, z_bg = z̄_bg + Δz_bg;
5. glimpse decoder(s) → α + RGB (+ depth) patches placed by the inverse STN; background decoder(s) at full
   resolution; depth-ordered compositing (:mod:`.compositing`).

Appearance branches: 2D-DLP has one RGB branch; 3D-DLP-D ``split`` has an RGB branch (α + RGB) and a depth
branch (depth), each with its own latents z_f^rgb/z_f^depth, z_bg^rgb/z_bg^depth, encoders and decoders;
``unified`` has one RGB-D branch (α + RGB + depth). ``Particles.z_f``/``z_bg`` concatenate the branches'
latents in that order (rgb first).

Stochasticity: in ``train()`` mode latents are sampled with the reparameterisation trick (torch's global RNG,
seeded by the trainer); in ``eval()`` mode the posterior means are used (Beta mean for z_t), so
``reconstruct``/``encode`` are deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from dlp3d.core.models.base import ReconOutput
from dlp3d.core.models.common.blocks import logit
from dlp3d.core.models.common.diagnostics import label_diagnostics
from dlp3d.core.particles import Particles

from .compositing import composite
from .config import DLP2DConfig, DLP3DDConfig, ImageDLPConfig
from .decoder import BackgroundDecoder, GlimpseDecoder
from .encoder import (
    AttributeEncoder,
    BackgroundEncoder,
    GlimpseEncoder,
    InteractionEncoder,
    centre_mean,
    glimpse_contrast,
    select_particles,
)
from .losses import image_dlp_losses
from .prior import PatchSSMPrior
from .stn2d import box_masks, extract_glimpses, place_glimpses

__all__ = ["ImageDLP", "DLP2D", "DLP3DD", "Branch"]


@dataclass(frozen=True)
class Branch:
    """One appearance branch: which input channels it encodes and what its decoders output.

    in_channels: indices into the model input; has_alpha: its glimpse decoder also outputs the α mask (first
    channel); colours: number of colour channels it reconstructs (patch and background).
    """

    name: str
    in_channels: tuple[int, ...]
    has_alpha: bool
    colours: int


def _gather(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """t ``[B, K, ...]``, idx ``[B, M]`` → ``[B, M, ...]``."""
    shape = idx.shape + (1,) * (t.dim() - 2)
    return torch.gather(t, 1, idx.reshape(shape).expand(*idx.shape, *t.shape[2:]))


def _rsample_normal(mu: torch.Tensor, logvar: torch.Tensor, sample: bool) -> torch.Tensor:
    if not sample:
        return mu
    return mu + torch.exp(0.5 * logvar) * torch.randn_like(mu)


class ImageDLP(nn.Module):
    """Common implementation; use :class:`DLP2D` or :class:`DLP3DD`.

    Input ``x [B, C_in, H, W]`` with H = W = ``cfg.image_size`` (see ``input_channels``).
    """

    model_name = "image-dlp"

    def __init__(self, cfg: ImageDLPConfig, in_channels: int, branches: tuple[Branch, ...]):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.in_channels = in_channels
        self.branches = branches
        g, s = cfg.glimpse_size, cfg.image_size
        fg_w = [cfg.base_channels * m for m in cfg.fg_mults]
        bg_w = [cfg.base_channels * m for m in cfg.bg_mults]
        h = cfg.mlp_hidden
        self.prior = PatchSSMPrior(in_channels, cfg.patch_size, cfg.prior_channels)
        self.attributes = AttributeEncoder(
            in_channels, g, fg_w, h, cfg.glimpse_ratio, cfg.offset_prior_std, cfg.scale_prior_std
        )
        self.appearance_enc = nn.ModuleDict(
            {b.name: GlimpseEncoder(len(b.in_channels), g, fg_w, h, cfg.d_obj) for b in branches}
        )
        self.bg_enc = nn.ModuleDict(
            {b.name: BackgroundEncoder(len(b.in_channels), s, bg_w, h, cfg.d_bg) for b in branches}
        )
        nb = len(branches)
        self.interaction = InteractionEncoder(
            5 + nb * cfg.d_obj,
            nb * cfg.d_bg,
            nb * cfg.d_obj,
            nb * cfg.d_bg,
            cfg.interaction_dim,
            cfg.interaction_layers,
            cfg.interaction_heads,
            h,
        )
        self.glimpse_dec = nn.ModuleDict(
            {b.name: GlimpseDecoder(cfg.d_obj, g, fg_w, h, int(b.has_alpha) + b.colours) for b in branches}
        )
        self.bg_dec = nn.ModuleDict(
            {b.name: BackgroundDecoder(cfg.d_bg, s, bg_w, h, b.colours) for b in branches}
        )
        if cfg.alpha_bias_init is not None:
            a0 = logit(cfg.alpha_bias_init)
            for b in branches:
                if b.has_alpha:
                    with torch.no_grad():
                        self.glimpse_dec[b.name].net.net[-1].bias[0] = a0
        if cfg.transparency_warmup > 0:  # a persistent pass counter, so a resumed run continues the warm-up
            self.register_buffer("train_steps", torch.zeros((), dtype=torch.long))

    # ------------------------------------------------------------------ input
    def _input(self, x: torch.Tensor, name: str = "x") -> torch.Tensor:
        """Validates ``x`` and returns the model input ``[B, in_channels, H, W]``."""
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"{name}: expected a torch.Tensor [B, C, H, W], got {type(x).__name__}")
        if x.dim() == 5:  # multi-view: one shared model over all views (see .multiview)
            x = x.reshape(-1, *x.shape[2:])
        if x.dim() != 4:
            raise ValueError(
                f"{name}: expected [B, C, H, W] or multi-view [B, V, C, H, W], got shape {tuple(x.shape)}"
            )
        s = self.cfg.image_size
        if x.shape[-2:] != (s, s):
            raise ValueError(
                f"{name}: expected {s}×{s} images (config image_size), got {tuple(x.shape[-2:])}"
            )
        x = self._select_channels(x, name)
        if not torch.isfinite(x).all():
            n = int((~torch.isfinite(x)).sum())
            raise ValueError(
                f"{name}: {n} non-finite values (NaN/inf). Depth must be normalised with invalid pixels "
                f"mapped to 1 "
                f"(the far plane), as the RGB-D datasets do (ARCHITECTURE.md, RGB-D samples)"
            )
        return x.float()

    def _select_channels(self, x: torch.Tensor, name: str) -> torch.Tensor:
        if x.shape[1] != self.in_channels:
            raise ValueError(
                f"{name}: {type(self).__name__} expects {self.in_channels} channels, got {x.shape[1]}"
            )
        return x

    def target(self, batch: dict) -> torch.Tensor:
        """The reconstruction target (the model input channels of ``batch['x']``)."""
        return self._input(batch["x"])

    # ------------------------------------------------------------------ encoder
    def _encode(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Full posterior of validated input ``x [B, C, H, W]``. Samples in train mode, means in eval mode."""
        cfg = self.cfg
        sample = self.training
        b, _, hh, ww = x.shape
        m, g = cfg.n_particles, cfg.glimpse_size
        proposals, proposal_var = self.prior(x)  # [B, K, 2]
        k = proposals.shape[1]
        anchor = torch.full_like(proposals, cfg.glimpse_ratio)
        glimpses = extract_glimpses(x, proposals, anchor, g)  # [B, K, C, g, g]
        att = self.attributes(glimpses.flatten(0, 1))
        att = {key: v.reshape(b, k, *v.shape[1:]) for key, v in att.items()}
        tau = cfg.selection_temperature if self.training else 0.0
        offset_logvar_all = att["offset_logvar"]  # [B, K, 2]: the selection's offset part, every proposal
        saliency, weight = None, 0.0
        if cfg.selection_contrast_weight > 0:
            saliency, weight = glimpse_contrast(glimpses), cfg.selection_contrast_weight
        elif cfg.selection_residual_weight > 0:
            res = extract_glimpses(self.background_residual(x), proposals, anchor, g)  # [B, K, 1, g, g]
            saliency, weight = centre_mean(res) + 1e-4, cfg.selection_residual_weight
        idx = select_particles(
            proposal_var,
            offset_logvar_all,
            m,
            tau,
            offset_weight=cfg.selection_offset_weight,
            saliency=saliency,
            saliency_weight=weight,
        )  # [B, M]
        att = {key: _gather(v, idx) for key, v in att.items()}
        base = _gather(proposals, idx)

        offset = _rsample_normal(att["offset_mu"], att["offset_logvar"], sample)
        z_p = base + offset
        z_s_logit = self._cap_scale(_rsample_normal(att["scale_mu"], att["scale_logvar"], sample))
        z_s = torch.sigmoid(z_s_logit)
        if sample:
            z_t = torch.distributions.Beta(att["t_a"], att["t_b"]).rsample()
        else:
            z_t = att["t_a"] / (att["t_a"] + att["t_b"])
        in_warmup = None
        if self.training and cfg.transparency_warmup > 0:  # warm-up: every particle on (no host sync)
            in_warmup = self.train_steps < cfg.transparency_warmup
            z_t = torch.where(in_warmup, torch.ones_like(z_t), z_t)

        # appearance glimpses at the posterior position/scale, one shared sampling call for all branches
        app = extract_glimpses(x, z_p, z_s, g)  # [B, M, C, g, g]
        f_bar = torch.cat(
            [
                self.appearance_enc[br.name](app[:, :, list(br.in_channels)].flatten(0, 1)).reshape(b, m, -1)
                for br in self.branches
            ],
            -1,
        ).float()
        active = (z_t.detach() > cfg.bg_mask_threshold).to(x.dtype)
        covered = (box_masks(z_p.detach(), z_s.detach(), hh, ww) * active[:, :, None, None]).amax(
            1, keepdim=True
        )
        keep = 1.0 - covered  # [B, 1, H, W]
        bg_bar = torch.cat(
            [self.bg_enc[br.name](x[:, list(br.in_channels)], keep) for br in self.branches], -1
        ).float()

        inter = self.interaction(torch.cat([z_p, z_s, z_t[..., None], f_bar], -1), bg_bar)
        z_c = _rsample_normal(inter["z_c_mu"], inter["z_c_logvar"], sample)
        f_mu, bg_mu = f_bar + inter["df_mu"], bg_bar + inter["dbg_mu"]
        z_f = _rsample_normal(f_mu, inter["df_logvar"], sample)
        z_bg = _rsample_normal(bg_mu, inter["dbg_logvar"], sample)
        d, dbg = cfg.d_obj, cfg.d_bg
        feat_post = {
            br.name: (f_mu[..., i * d : (i + 1) * d], inter["df_logvar"][..., i * d : (i + 1) * d])
            for i, br in enumerate(self.branches)
        }
        bg_post = {
            br.name: (bg_mu[..., i * dbg : (i + 1) * dbg], inter["dbg_logvar"][..., i * dbg : (i + 1) * dbg])
            for i, br in enumerate(self.branches)
        }
        return {
            "proposals": proposals,
            "proposal_var": proposal_var,
            "proposal_offset_logvar": offset_logvar_all,
            "selected": idx,
            "z_p": z_p,
            "z_p_mu": base + att["offset_mu"],
            "z_s": z_s,
            "z_s_logit": z_s_logit,
            "z_t": z_t,
            "in_warmup": in_warmup,
            "z_c": z_c,
            "z_f": z_f,
            "z_bg": z_bg,
            "bg_keep": keep,
            "offset_mu": att["offset_mu"],
            "offset_logvar": att["offset_logvar"],
            "scale_mu": att["scale_mu"],
            "scale_logvar": att["scale_logvar"],
            "t_a": att["t_a"],
            "t_b": att["t_b"],
            "z_c_mu": inter["z_c_mu"],
            "z_c_logvar": inter["z_c_logvar"],
            "feature_posteriors": feat_post,
            "bg_posteriors": bg_post,
        }

    @torch.no_grad()
    def background_residual(self, x: torch.Tensor) -> torch.Tensor:
        """``[B, 1, H, W]``: Σ_c (x − bg)² against the background the model paints for the whole image
        ``x [B, C, H, W]`` (every pixel kept for the background encoder, its mean latent decoded), without
        gradients."""
        keep = torch.ones_like(x[:, :1])
        bgs, xs = [], []
        for br in self.branches:
            xi = x[:, list(br.in_channels)]
            bgs.append(torch.sigmoid(self.bg_dec[br.name](self.bg_enc[br.name](xi, keep).float()).float()))
            xs.append(xi.float())
        return (torch.cat(xs, 1) - torch.cat(bgs, 1)).pow(2).sum(1, keepdim=True)

    # ------------------------------------------------------------------ decoder
    def _decode(self, z_p, z_s, z_t, z_c, z_f, z_bg) -> dict[str, torch.Tensor]:
        """Decodes particles. z_p, z_s ``[B, M, 2]``, z_t, z_c ``[B, M]``, z_f ``[B, M, n_branches·d_obj]``,
        z_bg ``[B, n_branches·d_bg]`` → recon ``[B, C, H, W]``, masks ``[B, M, H, W]``, bg_mask, bg,
        patches."""
        cfg = self.cfg
        b, m = z_p.shape[:2]
        s = cfg.image_size
        d, dbg = cfg.d_obj, cfg.d_bg
        alpha, colours, bgs = None, [], []
        for i, br in enumerate(self.branches):
            out = torch.sigmoid(
                self.glimpse_dec[br.name](z_f[..., i * d : (i + 1) * d].flatten(0, 1)).float()
            )
            out = out.reshape(b, m, *out.shape[1:])
            if br.has_alpha:
                alpha, out = out[:, :, :1], out[:, :, 1:]
            colours.append(out)
            bgs.append(torch.sigmoid(self.bg_dec[br.name](z_bg[:, i * dbg : (i + 1) * dbg]).float()))
        patches = torch.cat([alpha] + colours, 2)  # [B, M, 1 + C, g, g]
        placed = place_glimpses(patches, z_p, z_s, s, s)
        bg = torch.cat(bgs, 1)
        comp = composite(placed[:, :, :1], placed[:, :, 1:], z_t.float(), z_c.float(), bg)
        comp["bg"] = bg
        comp["patches"] = patches
        return comp

    # ------------------------------------------------------------------ protocol
    def forward(self, batch: dict) -> dict:
        """Training forward. batch['x'] ``[B, C, H, W]`` → encoder outputs + decoder outputs (``recon``...).

        A multi-view batch ``x [B, V, C, H, W]`` is folded to ``B · V`` single views (one shared model)."""
        x = self._input(batch["x"])
        enc = self._encode(x)
        dec = self._decode(enc["z_p"], enc["z_s"], enc["z_t"], enc["z_c"], enc["z_f"], enc["z_bg"])
        if self.training and self.cfg.transparency_warmup > 0:
            self.train_steps += 1
        return {**enc, **dec}

    def diagnostics(
        self, batch: dict, out: dict, groups: dict[str, list[int] | None] | None = None
    ) -> dict[str, float]:
        """Per-label diagnostics of a training forward (:mod:`dlp3d.core.models.common.diagnostics`: per
        label group the background mask, the particles' summed masks and the share of particles whose mean
        position lies on it or within 3 pixels of it, objects first); ``{}`` when the batch has no instance
        labels at the model's image size. The trainer logs them with every train row. Multi-view labels
        ``[B, V, H, W]`` fold like the images."""
        labels = batch.get("labels") if isinstance(batch, dict) else None
        s = self.cfg.image_size
        if labels is None or tuple(labels.shape[-2:]) != (s, s):
            return {}
        labels = labels.reshape(-1, s, s)
        if labels.shape[0] != out["masks"].shape[0]:
            return {}
        cover = out["masks"].sum(1)
        # a particle counts for an object within 3 pixels of it (5 % of a 64-pixel side: the cubes are 3–5)
        return label_diagnostics(
            out["bg_mask"],
            cover,
            out["z_p_mu"],
            out["z_t"],
            labels,
            groups,
            near=3.0,
            prefer_objects=True,
            box_side=out["z_s"],
        )

    def loss(self, batch: dict, out: dict) -> dict[str, torch.Tensor]:
        """All loss terms (``loss`` = total). See :mod:`.losses`."""
        x = self.target(batch)
        valid = batch.get("valid") if x.shape[1] == 4 else None
        if valid is not None:
            valid = valid.reshape(x.shape[0], 1, *x.shape[2:])
        return image_dlp_losses(
            self.cfg, x, out, depth_valid=valid, depth_weight=getattr(self.cfg, "depth_weight", 1.0)
        )

    @torch.no_grad()
    def reconstruct(self, batch: dict) -> ReconOutput:
        """Evaluation output (call in eval mode). recon has the model's input channels (RGB for 2D-DLP,
        RGB + normalised depth for 3D-DLP-D); scales are the full box side in normalised units (2 σ(z_s)).
        Multi-view input ``[B, V, C, H, W]`` gives the layout of :func:`.multiview.unfold_recon`."""
        out = self.forward(batch)
        rec = ReconOutput(
            recon=out["recon"].clamp(0, 1),
            entity_masks=out["masks"],
            bg_mask=out["bg_mask"],
            keypoints=out["z_p"],
            scales=2.0 * out["z_s"],
            presence=out["z_t"],
        )
        x = batch["x"]
        if x.dim() == 5:
            from .multiview import unfold_recon

            return unfold_recon(rec, x.shape[0], x.shape[1])
        return rec

    def encode(self, x: torch.Tensor):
        """``x [B, C, H, W]`` → :class:`dlp3d.core.particles.Particles` (z_p, z_s in logit space, z_t,
        z_f, z_bg, z_c, proposals).
        For multi-view ``x [B, V, C, H, W]`` use :func:`.multiview.encode_multiview`."""
        if isinstance(x, torch.Tensor) and x.dim() == 5:
            raise ValueError("x: multi-view input; use dlp3d.core.models.image.multiview.encode_multiview")
        enc = self._encode(self._input(x))
        return Particles(
            z_p=enc["z_p"],
            z_s=enc["z_s_logit"],
            z_t=enc["z_t"],
            z_f=enc["z_f"],
            z_bg=enc["z_bg"],
            z_c=enc["z_c"],
            proposals=enc["proposals"],
        )

    def decode(self, particles) -> dict[str, torch.Tensor]:
        """Particles → ``recon [B, C, H, W]``, ``masks [B, M, H, W]``, ``bg_mask [B, 1, H, W]``,
        ``bg``, ``patches``."""
        if particles.z_c is None:
            raise ValueError("particles.z_c: image models need the composition order z_c (got None)")
        return self._decode(
            particles.z_p,
            torch.sigmoid(self._cap_scale(particles.z_s)),
            particles.z_t,
            particles.z_c,
            particles.z_f,
            particles.z_bg,
        )

    def _cap_scale(self, z_s_logit: torch.Tensor) -> torch.Tensor:
        """Scale logits capped at ``logit(max_scale)``, so every box side ``sigmoid(z_s)`` (in the forward, in
        the encoded particles, and for particles decoded from elsewhere) is at most ``max_scale``; unchanged
        at the default 1."""
        m = self.cfg.max_scale
        return z_s_logit if m >= 1.0 else z_s_logit.clamp(max=logit(m))


class DLP2D(ImageDLP):
    """2D-DLP: RGB particles. Accepts ``x`` with 3 (RGB) or 4 (RGB-D: the depth channel is
    ignored) channels."""

    model_name = "2d-dlp"

    def __init__(self, cfg: DLP2DConfig):
        super().__init__(cfg, 3, (Branch("rgb", (0, 1, 2), True, 3),))

    def _select_channels(self, x: torch.Tensor, name: str) -> torch.Tensor:
        if x.shape[1] not in (3, 4):
            raise ValueError(f"{name}: 2D-DLP expects 3 (RGB) or 4 (RGB-D) channels, got {x.shape[1]}")
        return x[:, :3]


class DLP3DD(ImageDLP):
    """3D-DLP-D: RGB + normalised depth ``x [B, 4, H, W]``; ``split`` or ``unified`` appearance encoding."""

    model_name = "3d-dlp-d"

    def __init__(self, cfg: DLP3DDConfig):
        if cfg.encoding == "split":
            branches = (Branch("rgb", (0, 1, 2), True, 3), Branch("depth", (3,), False, 1))
        elif cfg.encoding == "unified":
            branches = (Branch("rgbd", (0, 1, 2, 3), True, 4),)
        else:
            raise ValueError(f"DLP3DDConfig.encoding: expected 'split' or 'unified', got {cfg.encoding!r}")
        super().__init__(cfg, 4, branches)

    def _select_channels(self, x: torch.Tensor, name: str) -> torch.Tensor:
        if x.shape[1] != 4:
            raise ValueError(
                f"{name}: 3D-DLP-D expects 4 channels (RGB + depth normalised by near/far), got {x.shape[1]}"
            )
        return x
