"""Configs of the image-space particle models: 2D-DLP (DLPv3-style, RGB) and 3D-DLP-D (RGB-D).

Names from the paper, explained once:

- ``z_p``  particle position (x, y) in normalised image coordinates [-1, 1] (x indexes W, row 0 is the top);
- ``z_s``  particle scale: the side of the particle's box as a fraction of the image side, per axis, in (0, 1)
           (the latent lives in logit space; ``sigmoid`` maps it to the fraction);
- ``z_t``  transparency / presence in [0, 1] (Beta posterior);
- ``z_c``  composition order ("depth" in DLPv3): smaller ``z_c`` is drawn in front (weight ``σ(−z_c)``);
- ``z_f``  particle appearance latent (``d_obj`` per appearance branch);
- ``z_bg`` background appearance latent (``d_bg`` per appearance branch);
- ``K``    keypoint proposals = number of prior patches ``(image_size / patch_size)²``; ``M`` particles kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from dlp3d.core.config import Config, ConfigError, doc

__all__ = ["ImageDLPConfig", "DLP2DConfig", "DLP3DDConfig"]


@dataclass
class ImageDLPConfig(Config):
    """Fields shared by 2D-DLP and 3D-DLP-D. Defaults are the paper's 3D-DLP-D GenericShapes column."""

    image_size: int = doc(64, "input image side H = W in pixels (the dataset's resolution)")
    patch_size: int = doc(8, "prior patch side in pixels; K = (image_size / patch_size)² keypoint proposals")
    n_particles: int = doc(30, "M: number of foreground particles kept out of the K proposals")
    glimpse_ratio: float = doc(0.25, "glimpse side / image side (the scale prior's centre is its logit)")
    max_scale: float = doc(
        1.0,
        "largest particle box side (fraction of the image side): z_s = min(sigmoid(logit), max_scale) for "
        "glimpses and placement (1 = no cap, the paper's form). On robot frames the reconstruction otherwise "
        "grows the boxes to most of the image, whatever the scale prior's σ, and each particle paints a "
        "blurred part of the scene instead of an object",
        compat=1.0,
    )
    d_obj: int = doc(4, "appearance latent size z_f per appearance branch")
    d_bg: int = doc(4, "background latent size z_bg per appearance branch")
    base_channels: int = doc(32, "base CNN width; stage widths are base_channels × the multipliers")
    fg_mults: tuple[int, ...] = doc(
        (1, 4, 8),
        "glimpse CNN (attribute/appearance encoders, glimpse decoder) width multipliers",
        renamed_from="fg_ch_mult",
    )
    bg_mults: tuple[int, ...] = doc(
        (1, 1, 1, 2, 4),
        "background CNN width multipliers; one stride-2 stage each (image_size / 2^len ≥ 1)",
        renamed_from="bg_ch_mult",
    )
    prior_channels: int = doc(32, "width of the patch-wise prior CNN")
    mlp_hidden: int = doc(256, "hidden width of the MLP heads")
    interaction_dim: int = doc(256, "token width of the interaction encoder (transformer)")
    interaction_layers: int = doc(1, "transformer layers of the interaction encoder")
    interaction_heads: int = doc(1, "attention heads of the interaction encoder")
    selection_temperature: float = doc(
        0.0,
        "τ of the Gumbel-top-M particle selection in training (0 = the deterministic most-certain rule, "
        "always used in eval mode); see encoder.select_particles",
    )
    selection_offset_weight: float = doc(
        1.0,
        "w in the selection uncertainty u = Σ_axes (var_prop + w·exp(offset_logvar)): 1 = DLPv3 and the "
        "paper "
        "(proposal + offset uncertainty); 0 = the proposal variance only, so an untrained offset head does "
        "not decide which proposals are kept (the voxel models' field of the same name)",
        compat=1.0,
    )
    selection_contrast_weight: float = doc(
        0.0,
        "c ≥ 0: the M-of-K selection also favours proposals whose glimpse centre stands out from its "
        "surround (score −log u + c·log relative contrast, encoder.glimpse_contrast), so a small object on "
        "a uniform table is kept; 0 = the paper's uncertainty-only rule. On robot frames the uncertainty "
        "rule keeps particles in proportion to each region's area and none lands on the cubes",
        compat=0.0,
    )
    selection_residual_weight: float = doc(
        0.0,
        "r ≥ 0: the M-of-K selection also favours proposals where the model's own background (encoded from "
        "the whole image, no particle masked) fails to reproduce the input: score −log u + r·log relative "
        "residual over the glimpse centre. The background paints the static scene, edges included, so the "
        "residual is left on what moves (the cubes, the arm); 0 = the paper's rule",
        compat=0.0,
    )
    bg_mask_threshold: float = doc(
        0.2, "particles with z_t above this are masked out of the background input"
    )
    transparency_warmup: int = doc(
        0,
        "training forward passes during which every particle is kept on (z_t = 1 in the decoder), so the "
        "glimpse decoders learn shape and colour before the transparency gate can switch particles off (the "
        "voxel models' field of the same name); 0 disables",
        compat=0,
    )
    transparency_warmup_kl: bool = doc(
        True,
        "train the z_t posterior toward its Beta prior during the transparency warm-up; false starts the "
        "z_t KL at the hand-off, so z_t leaves the warm-up near its initial value and the reconstruction "
        "decides (the voxel models' field of the same name)",
        compat=True,
    )
    alpha_bias_init: float | None = doc(
        None,
        "the glimpse decoder's alpha-logit bias starts at logit(this), so untrained glimpses are nearly "
        "transparent instead of painting grey at alpha 0.5 over the background (the voxel models' field of "
        "the same name); None = PyTorch's default init",
        compat=None,
    )
    # priors (paper appendix, prior table; glimpse_ratio 0.25 column)
    offset_prior_std: float = doc(
        0.2, "σ of the position-offset prior N(0, σ²) (0.1 for glimpse ratio 0.125)"
    )
    scale_prior_std: float = doc(
        0.3, "σ of the scale prior N(logit(glimpse_ratio), σ²) (0.15 for ratio 0.125)"
    )
    depth_prior_std: float = doc(1.0, "σ of the composition-order prior N(0, σ²) on z_c")
    transparency_prior: tuple[float, float] = doc((0.01, 0.01), "Beta(a, b) prior on z_t")
    feature_prior_std: float = doc(1.0, "σ of the N(0, σ²) prior on z_f and z_bg")
    kp_prior: Literal["fixed", "ssm"] = doc(
        "fixed",
        "variance each SSM proposal carries in the keypoint Chamfer-KL: 'fixed' = offset_prior_std² "
        "(default); 'ssm' = the SSM variance + kp_prior_var_min (lets the prior flatten its heatmaps; see "
        "losses.py)",
    )
    kp_prior_var_min: float = doc(
        1e-3, "with kp_prior='ssm': floor added to the SSM variances (normalised units²)"
    )
    # loss weights
    beta_rec: float = doc(1.0, "weight of the reconstruction terms (paper: 1)")
    beta_kl: float = doc(0.08, "β_KL: weight of the whole KL term (paper GenericShapes: 0.08)")
    beta_f: float = doc(0.005, "β_f: extra weight of the appearance/background KLs inside the KL term")
    beta_obj: float = doc(0.08, "β_obj: weight of the active-particle regulariser (Σ_m z_t^m)²")

    @property
    def n_proposals(self) -> int:
        """K = number of prior patches."""
        return (self.image_size // self.patch_size) ** 2

    @property
    def glimpse_size(self) -> int:
        """Glimpse / decoded patch side in pixels: round(glimpse_ratio · image_size)."""
        return int(round(self.glimpse_ratio * self.image_size))

    def validate(self) -> None:
        name = type(self).__name__
        if self.image_size < 8:
            raise ConfigError(f"{name}.image_size: must be >= 8, got {self.image_size}")
        if self.patch_size < 2 or self.image_size % self.patch_size:
            raise ConfigError(
                f"{name}.patch_size: must be >= 2 and divide image_size={self.image_size}, "
                f"got {self.patch_size}"
            )
        if not 1 <= self.n_particles <= self.n_proposals:
            raise ConfigError(
                f"{name}.n_particles: must be in [1, K={self.n_proposals}] (K = (image_size/patch_size)²), "
                f"got {self.n_particles}"
            )
        if not 0.0 < self.glimpse_ratio < 1.0:
            raise ConfigError(f"{name}.glimpse_ratio: must be in (0, 1), got {self.glimpse_ratio}")
        if not self.glimpse_ratio <= self.max_scale <= 1.0:
            raise ConfigError(
                f"{name}.max_scale: must be in [glimpse_ratio, 1] = [{self.glimpse_ratio}, 1], "
                f"got {self.max_scale}"
            )
        g = self.glimpse_size
        n_down = len(self.fg_mults)
        if g < 4 or g % (2**n_down):
            raise ConfigError(
                f"{name}.glimpse_ratio: glimpse side round({self.glimpse_ratio}·{self.image_size})={g} "
                f"must be "
                f">= 4 and divisible by 2^len(fg_mults)={2**n_down} (one stride-2 stage per multiplier)"
            )
        if not self.fg_mults or not self.bg_mults:
            raise ConfigError(f"{name}.fg_mults/bg_mults: must be non-empty")
        if self.image_size % (2 ** len(self.bg_mults)):
            raise ConfigError(
                f"{name}.bg_mults: {len(self.bg_mults)} stride-2 stages need image_size divisible by "
                f"{2 ** len(self.bg_mults)}, got {self.image_size}"
            )
        for f in (
            "d_obj",
            "d_bg",
            "base_channels",
            "prior_channels",
            "mlp_hidden",
            "interaction_dim",
            "interaction_layers",
            "interaction_heads",
        ):
            if getattr(self, f) < 1:
                raise ConfigError(f"{name}.{f}: must be >= 1, got {getattr(self, f)}")
        if self.interaction_dim % self.interaction_heads:
            raise ConfigError(f"{name}.interaction_heads: must divide interaction_dim={self.interaction_dim}")
        for f in (
            "offset_prior_std",
            "scale_prior_std",
            "depth_prior_std",
            "feature_prior_std",
            "kp_prior_var_min",
        ):
            if not getattr(self, f) > 0:
                raise ConfigError(f"{name}.{f}: must be > 0, got {getattr(self, f)}")
        if self.selection_contrast_weight > 0 and self.selection_residual_weight > 0:
            raise ConfigError(
                f"{name}.selection_residual_weight: one saliency term at a time "
                f"(selection_contrast_weight is {self.selection_contrast_weight}); set the other to 0"
            )
        if self.transparency_warmup < 0:
            raise ConfigError(f"{name}.transparency_warmup: must be >= 0, got {self.transparency_warmup}")
        if self.alpha_bias_init is not None and not 0.0 < self.alpha_bias_init < 1.0:
            raise ConfigError(
                f"{name}.alpha_bias_init: must be in (0, 1) or None, got {self.alpha_bias_init}"
            )
        if min(self.transparency_prior) <= 0:
            raise ConfigError(f"{name}.transparency_prior: Beta concentrations must be > 0")
        for f in (
            "beta_rec",
            "beta_kl",
            "beta_f",
            "beta_obj",
            "selection_temperature",
            "selection_offset_weight",
            "selection_contrast_weight",
            "selection_residual_weight",
        ):
            if getattr(self, f) < 0:
                raise ConfigError(f"{name}.{f}: must be >= 0, got {getattr(self, f)}")

    def __post_init__(self) -> None:
        self.fg_mults = tuple(self.fg_mults)
        self.bg_mults = tuple(self.bg_mults)
        self.transparency_prior = tuple(self.transparency_prior)

    @property
    def scale_prior_mu(self) -> float:
        """logit(glimpse_ratio): centre of the scale prior (paper's prior table)."""
        return math.log(self.glimpse_ratio / (1.0 - self.glimpse_ratio))


@dataclass
class DLP2DConfig(ImageDLPConfig):
    """2D-DLP (DLPv3-style): RGB only; on RGB-D datasets the depth channel is ignored."""


@dataclass
class DLP3DDConfig(ImageDLPConfig):
    """3D-DLP-D: RGB + normalised depth (4 channels); attributes from all channels."""

    encoding: Literal["split", "unified"] = doc(
        "split",
        "'split' (paper default): separate RGB and depth appearance latents, each with its own encoders and "
        "decoders; 'unified': one latent for all 4 channels (the paper's ablation)",
    )
    depth_weight: float = doc(1.0, "weight of the depth MSE relative to the RGB MSE (paper: 1)")

    def validate(self) -> None:
        super().validate()
        if self.depth_weight < 0:
            raise ConfigError(f"DLP3DDConfig.depth_weight: must be >= 0, got {self.depth_weight}")
