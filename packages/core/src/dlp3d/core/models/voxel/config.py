"""Configuration of the voxel particle models 3D-DLP-VC (RGB voxels) and 3D-DLP-V (occupancy voxels).

Defaults are the paper's (GenericShapes column of the voxel hyperparameter table, the prior table for
glimpse ratio 0.25, and the authors' code defaults where the paper is silent).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from dlp3d.core.config import Config, ConfigError, doc

__all__ = ["DLP3DVoxelConfig"]


@dataclass
class DLP3DVoxelConfig(Config):
    """3D-DLP-V / 3D-DLP-VC. Names follow the paper: z_p position, z_s scale, z_t transparency,
    z_f particle appearance, z_bg background; K proposals from the prior, M particles kept."""

    variant: Literal["rgb", "occ"] = doc(
        "rgb", "'rgb' = 3D-DLP-VC (3-channel RGB voxels), 'occ' = 3D-DLP-V (occupancy)"
    )
    # --- prior -------------------------------------------------------------------------------------------
    prior: Literal["kmeans", "ssm", "ssm-raw"] = doc(
        "kmeans",
        "keypoint proposals: 'kmeans' (appearance-aware for rgb, geometry-only for occ; the paper's method), "
        "'ssm' (spatial softmax on a learned 3D heatmap per patch) or 'ssm-raw' (spatial softmax on the raw "
        "voxels per patch) — the two ablation priors",
    )
    n_proposals: int = doc(
        64,
        "K: number of keypoint proposals (exactly this many; SSM priors need a cube, e.g. 64)",
        renamed_from="num_proposals",
    )
    n_particles: int = doc(
        16, "M: particles kept (the M most confident of the K proposals)", renamed_from="num_particles"
    )
    kmeans_iters: int = doc(5, "Lloyd iterations after k-means++ seeding (paper: 5)")
    kmeans_keep: int = doc(
        4000, "N_keep: voxels kept per sample (top by L* for rgb; a random subset for occ)"
    )
    kmeans_samples: int = doc(
        2048, "n_samp: voxels sampled from the kept set (∝ L* for rgb, uniform for occ)"
    )
    kmeans_ridge: float = doc(1e-4, "λ: ridge added to each intra-cluster covariance (normalised units²)")
    kmeans_min_weight: float = doc(
        1e-3,
        "a sample whose kept voxels' total lightness weight (rgb) or count (occ) is below this is treated as "
        "empty and gets the fallback lattice proposals with covariance `fallback_var`·I",
    )
    fallback_var: float = doc(1.0, "isotropic variance of fallback proposals (empty clusters / empty grids)")
    # --- glimpses, scales, patches -----------------------------------------------------------------------
    glimpse_ratio: float = doc(
        0.25,
        "glimpse side as a fraction of the grid side; the scale prior's mean is logit(glimpse_ratio)",
        renamed_from="anchor_s",
    )
    max_scale: float = doc(
        0.5,
        "largest particle box side (fraction of the grid side) used for placement; "
        "scales are clamped to it so "
        "that each particle touches only a window of ceil(max_scale·(1+1/P)·N)+2 voxels per axis",
    )
    patch_size: int = doc(
        16, "P: side of each particle's decoded canonical patch (P³ voxels); divisible by 2^len(fg_mults)"
    )
    # --- networks ----------------------------------------------------------------------------------------
    base_channels: int = doc(32, "base CNN channel count (paper: 32)")
    fg_mults: tuple[int, ...] = doc((1, 2, 4), "glimpse/particle CNN channel multipliers per level")
    bg_mults: tuple[int, ...] = doc(
        (1, 1, 1, 2, 4), "background CNN channel multipliers per level (each level halves)"
    )
    glimpse_stem_stride: Literal[1, 2] = doc(
        1,
        "stride of the first glimpse-CNN level: 1 = full glimpse resolution; 2 = halve it first "
        "(≈ 3× cheaper attribute/appearance encoders; the cpu and paper presets use 2)",
    )
    hidden_dim: int = doc(256, "MLP hidden width and interaction-transformer width")
    d_obj: int = doc(4, "d_obj: particle appearance latent z_f dimension")
    d_bg: int = doc(4, "d_bg: background latent z_bg dimension")
    interaction_layers: int = doc(1, "interaction-encoder transformer layers (authors: 1)")
    interaction_heads: int = doc(1, "interaction-encoder attention heads (authors: 1)")
    selection_offset_weight: float = doc(
        1.0,
        "w in the M-of-K selection score trace(Σ_k) + w·Σ_d exp(offset_logvar_kd) (smallest kept): 1 = the "
        "paper's 'proposal and offset uncertainties'; 0 = the proposal covariance trace only, as the "
        "authors' code selects. At initialisation the untrained offset term (≈ 3 summed over axes) dwarfs "
        "the traces (≈ 0.006 for a cube, 0.04 for the table on MimicGen at 32³), so with w = 1 the choice "
        "is the head's noise and small objects are rarely kept",
        compat=1.0,
    )
    selection_min_distance: float = doc(
        0.0,
        "suppression radius (normalised units: the grid spans 2) of the M-of-K selection: after each kept "
        "proposal, those closer than this go behind every other one (models/common/selection.py); 0 = the "
        "paper's plain M smallest scores. On robot frames the prior puts 2-3 compact clusters on one cube "
        "and the plain rule keeps them all, so the cube is split between particles",
        compat=0.0,
    )
    posterior_init: Literal["default", "prior"] = doc(
        "default",
        "initial log-variances of the offset and scale posteriors: 'default' ≈ 0 (std 1: a sampled offset "
        "then moves a particle by up to the whole grid half-width and its scale by ±1 in logit, so early "
        "training sees particles at random places); 'prior' = the priors' log σ² (the final-layer biases), "
        "so sampling starts as wide as the prior allows",
        compat="default",
    )
    bg_mask_threshold: float = doc(
        0.2, "particles with z_t above this mask their box out of the background encoder's input"
    )
    transparency_warmup: int = doc(
        0,
        "training forward passes during which every particle is kept on (z_t = 1 in the decoder; whether "
        "the z_t posterior's KL still trains meanwhile: transparency_warmup_kl), so the patch decoders "
        "learn shape and colour before the transparency gate can switch particles off; 0 disables (the cpu "
        "preset uses 10% of its steps)",
    )
    transparency_warmup_kl: bool = doc(
        True,
        "train the z_t posterior toward its Beta prior during the transparency warm-up. The tied Beta KL is "
        "symmetric in the logit, so with no reconstruction gradient it drives every particle's logit to one "
        "end; where that end is 'off' (3D-DLP-V cpu seeds 1 and 2: logit -4.6 for all particles), every "
        "particle switches off at the hand-off and never recovers. false: the KL on z_t starts with the "
        "hand-off, so z_t leaves the warm-up near its initial Beta(1, 1) and the reconstruction decides",
        compat=True,
    )
    alpha_bias_init: float = doc(
        0.05,
        "rgb: the particle decoder's alpha-logit bias starts at logit(this), so untrained patches are nearly "
        "transparent (at 0.5 they paint grey over the empty voxels of their boxes and the optimiser switches "
        "the particles off before they learn the objects)",
    )
    static_background: bool = doc(
        False,
        "z_bg ≡ 0: no background encoder; the background decoder paints one learned volume for every sample "
        "(the table and walls), so nothing that moves (arm, cubes) can be explained by the background",
        compat=False,
    )
    bg_profile: Literal["volume", "height"] = doc(
        "volume",
        "what the background decoder may paint: 'volume' = any voxel volume; 'height' = one colour (or "
        "occupancy) per height layer, its output averaged over the two horizontal axes, so it paints the "
        "table's horizontal slab but nothing local (a cube or the arm cannot be background, even where a "
        "cube usually stands: a static background otherwise paints a blob there); the grid's first axis "
        "(D) is height",
        compat="volume",
    )
    prior_residual_floor: float | None = doc(
        None,
        "rgb with static_background: the K-means prior weights each voxel by its L* times (floor + the "
        "squared colour residual between the input and the learned static background), so proposals go "
        "where the background does not already explain the scene (the moving arm and cubes) instead of "
        "onto the table, which otherwise holds half the selected particles; the floor keeps every lit "
        "voxel a candidate while the background is untrained. None = the paper's L* weights",
        compat=None,
    )
    bg_warmup: int = doc(
        0,
        "foreground first: training forward passes during which the background paints nothing (its colour "
        "or occupancy is multiplied by r = 0), so the particles must explain the scene before the background "
        "can take it (on robot frames the background otherwise paints > 99 % of every occupied voxel by step "
        "0 and a particle's colour gradient, scaled by its alpha, vanishes); 0 disables",
        compat=0,
    )
    bg_ramp: int = doc(
        0,
        "forward passes after bg_warmup over which r rises linearly from 0 to 1 (0 = a step at bg_warmup)",
        compat=0,
    )
    bg_out_init_std: float | None = doc(
        None,
        "std of the background decoder's final conv weights at initialisation (bias 0 for rgb); None = "
        "PyTorch's default init. Small values start the background near a constant (the authors use 0.005)",
        compat=None,
    )
    composite: Literal["paper", "authors"] = doc(
        "paper",
        "rgb compositing: 'paper' x̂ = m_bg·c_bg + (1 − m_bg)·c_obj; 'authors' x̂ = m_bg·c_bg + c_obj (the "
        "authors' code: the particle colour is not scaled by its coverage, so a faint particle still gets "
        "its full colour gradient)",
        compat="paper",
    )
    occ_bias_init: float = doc(0.05, "p0: the final occupancy-logit biases start at logit(p0) (paper: 0.05)")
    # --- losses ------------------------------------------------------------------------------------------
    chroma: bool = doc(
        True, "rgb: add the chroma loss on ground-truth-occupied voxels (False = the no-chroma ablation)"
    )
    lambda_chroma: float = doc(500.0, "λ_chroma: weight of the chroma term (paper: 500)")
    occ_loss: Literal["bce_dice", "mse"] = doc(
        "bce_dice", "occ: 'bce_dice' = positive-weighted BCE + λ_dice soft Dice (paper); 'mse' = the ablation"
    )
    lambda_dice: float = doc(0.2, "λ_dice: weight of the soft Dice term (paper: 0.2)")
    dice_eps: float = doc(1e-6, "ε of the soft Dice term (paper: 1e-6)")
    beta_rec: float = doc(1.0, "β_rec: weight of the reconstruction loss (paper: 1)")
    beta_kl: float = doc(0.2, "β_KL: weight of the KL terms (GenericShapes: 0.2)")
    beta_f: float = doc(
        0.005, "β_f: extra weight of the appearance (z_f, z_bg) KLs inside the KL term (paper: 0.005)"
    )
    beta_kl_bg: float | None = doc(
        None,
        "weight of KL(z_bg) inside the KL term; None = β_f (the paper). The background latent's KL weight is "
        "then β_KL·β_f (0.001 at GenericShapes' β), cheap enough for z_bg to encode the arm pose",
        compat=None,
    )
    occupied_weight: float = doc(
        1.0,
        "rgb: weight of ground-truth-occupied voxels in the summed colour MSE (empty voxels keep 1). Most "
        "of a particle's window is empty, so at weight 1 any alpha outside its object costs more than the "
        "object gains",
        compat=1.0,
    )
    beta_obj: float = doc(0.02, "β_obj: weight of the active-particle regulariser (Σ_m z_t)² (paper: 0.02)")
    beta_overlap: float = doc(
        0.0,
        "β_overlap: weight of the ownership-overlap term L_overlap = Σ_u [(Σ_m ᾱ_m)² − Σ_m ᾱ_m²] "
        "= Σ_u 2 Σ_{i<j} ᾱ_i ᾱ_j (rgb: ᾱ = z_t·α; occ: z_t·π), summed over voxels like L_rec and averaged "
        "over the batch. It is zero wherever at most one particle paints a voxel, so it leaves coverage "
        "alone and only makes two particles on one object compete (on robot frames two particles otherwise "
        "share one cube: the compositing's normalised densities make a split as cheap as one owner). z_t is "
        "detached in it, so particles compete through their masks, not by switching off (with z_t attached "
        "the ownership form left 3 of 12 particles on and cube B to the background by step 400). 0 = the "
        "paper",
        compat=0.0,
    )
    overlap_form: Literal["alpha", "ownership"] = doc(
        "alpha",
        "form of L_overlap: 'alpha' Σ_u [(Σ ᾱ)² − Σ ᾱ²] (it also falls when every particle dims); "
        "'ownership' Σ_u occ(u)·(1 − Σ_m w_m²), the same overlap as a share of the voxel's density, on "
        "ground-truth occupied voxels only (scale-free: no reward for fainter particles; rgb needs "
        "batch['occ'])",
        compat="alpha",
    )
    offset_prior_std: float = doc(
        0.2,
        "σ of the offset prior N(0, σ²) on Δz_p (0.2 at glimpse ratio 0.25)",
        renamed_from="prior_offset_std",
    )
    scale_prior_std: float = doc(
        0.3,
        "σ of the scale prior N(logit(glimpse_ratio), σ²) on z_s (0.3 at glimpse ratio 0.25)",
        renamed_from="prior_scale_std",
    )
    transparency_prior: tuple[float, float] = doc(
        (0.01, 0.01),
        "(a, b) of the transparency prior Beta(a, b) on z_t (paper: 0.01, 0.01)",
        renamed_from=("prior_t_a", "prior_t_b"),
    )

    def __post_init__(self) -> None:
        self.fg_mults = tuple(self.fg_mults)
        self.bg_mults = tuple(self.bg_mults)
        self.transparency_prior = tuple(self.transparency_prior)

    @property
    def kl_bg_weight(self) -> float:
        """Weight of KL(z_bg) inside the KL term (``beta_kl_bg``, or β_f when unset)."""
        return self.beta_f if self.beta_kl_bg is None else self.beta_kl_bg

    @property
    def in_channels(self) -> int:
        """Model-input channels: 3 for rgb, 1 for occ."""
        return 3 if self.variant == "rgb" else 1

    def glimpse_size(self, spatial_shape: tuple[int, int, int]) -> int:
        """Glimpse side in voxels: round(glimpse_ratio · (S − 1)) with S the largest grid side (16 at 64³,
        0.25)."""
        return max(2, round(self.glimpse_ratio * (max(spatial_shape) - 1)))

    def validate(self) -> None:
        def err(name: str, msg: str) -> None:
            raise ConfigError(f"DLP3DVoxelConfig.{name}: {msg}, got {getattr(self, name)!r}")

        for name in (
            "n_proposals",
            "n_particles",
            "kmeans_keep",
            "kmeans_samples",
            "patch_size",
            "base_channels",
            "hidden_dim",
            "d_obj",
            "d_bg",
            "interaction_layers",
            "interaction_heads",
        ):
            if getattr(self, name) < 1:
                err(name, "must be >= 1")
        for name in ("kmeans_iters", "transparency_warmup", "bg_warmup", "bg_ramp"):
            if getattr(self, name) < 0:
                err(name, "must be >= 0")
        if self.beta_kl_bg is not None and self.beta_kl_bg < 0:
            err("beta_kl_bg", "must be >= 0 (or None = beta_f)")
        if self.bg_out_init_std is not None and not self.bg_out_init_std > 0:
            err("bg_out_init_std", "must be > 0 (or None = the default init)")
        if self.prior_residual_floor is not None:
            if not self.prior_residual_floor > 0:
                err("prior_residual_floor", "must be > 0 (or None = the paper's L* weights)")
            if not (self.static_background and self.variant == "rgb" and self.prior == "kmeans"):
                err(
                    "prior_residual_floor",
                    "needs variant='rgb', prior='kmeans' and static_background=true (the residual is taken "
                    "against the one learned background volume)",
                )
        if self.n_particles > self.n_proposals:
            raise ConfigError(
                f"DLP3DVoxelConfig.n_particles: M={self.n_particles} must be <= "
                f"n_proposals K={self.n_proposals}"
            )
        if not 0.0 < self.glimpse_ratio < 1.0:
            err("glimpse_ratio", "must be in (0, 1)")
        if not self.glimpse_ratio <= self.max_scale <= 1.0:
            err("max_scale", f"must be in [glimpse_ratio={self.glimpse_ratio}, 1]")
        for name in ("occ_bias_init", "alpha_bias_init"):
            if not 0.0 < getattr(self, name) < 1.0:
                err(name, "must be in (0, 1)")
        if self.patch_size % (2 ** len(self.fg_mults)) != 0:
            err("patch_size", f"must be divisible by 2^len(fg_mults) = {2 ** len(self.fg_mults)}")
        if not self.fg_mults or not self.bg_mults:
            raise ConfigError("DLP3DVoxelConfig.fg_mults/bg_mults: must be non-empty")
        if self.hidden_dim % self.interaction_heads != 0:
            err("interaction_heads", f"must divide hidden_dim={self.hidden_dim}")
        if self.prior in ("ssm", "ssm-raw"):
            k = round(self.n_proposals ** (1.0 / 3.0))
            if k**3 != self.n_proposals:
                err(
                    "n_proposals",
                    f"the '{self.prior}' prior tiles the grid into k³ patches, so K must be a cube",
                )
        for name in ("offset_prior_std", "scale_prior_std", "fallback_var", "dice_eps"):
            if not getattr(self, name) > 0:
                err(name, "must be > 0")
        if not min(self.transparency_prior) > 0:
            err("transparency_prior", "Beta concentrations must be > 0")
        for name in (
            "lambda_chroma",
            "lambda_dice",
            "beta_rec",
            "beta_kl",
            "beta_f",
            "beta_obj",
            "beta_overlap",
            "kmeans_ridge",
            "kmeans_min_weight",
            "selection_offset_weight",
            "selection_min_distance",
            "occupied_weight",
        ):
            if getattr(self, name) < 0:
                err(name, "must be >= 0")
