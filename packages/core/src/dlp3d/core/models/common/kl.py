"""Closed-form KL divergences used by every DLP variant (all shapes broadcast; no reduction here).

Gaussian posteriors are parameterised by ``mu`` and ``logvar`` (log σ²); Beta posteriors by concentrations
``a, b > 0``. Each function returns the KL per element (summed over the last, feature dimension for the
Gaussians when ``sum_last=True``); masking by transparency and the β weights are applied by the model's loss.
"""

from __future__ import annotations

import torch

__all__ = ["kl_gaussian", "kl_beta", "masked_sum"]

_LOGVAR_MIN, _LOGVAR_MAX = -20.0, 10.0


def kl_gaussian(
    mu: torch.Tensor,
    logvar: torch.Tensor,
    prior_mu: torch.Tensor | float = 0.0,
    prior_std: torch.Tensor | float = 1.0,
    *,
    sum_last: bool = True,
) -> torch.Tensor:
    """KL( N(mu, exp(logvar)) || N(prior_mu, prior_std²) ).

    Per element: ½ [ σ²/s² + (mu − m)²/s² − 1 − log σ² + log s² ]. ``logvar`` is clamped to [-20, 10] for
    numerical health (fp32 and bf16).
    """
    logvar = logvar.float().clamp(_LOGVAR_MIN, _LOGVAR_MAX)
    mu = mu.float()
    prior_std = torch.as_tensor(prior_std, dtype=torch.float32, device=mu.device)
    prior_mu = torch.as_tensor(prior_mu, dtype=torch.float32, device=mu.device)
    prior_logvar = 2.0 * torch.log(prior_std)
    var_ratio = torch.exp(logvar - prior_logvar)
    kl = 0.5 * (var_ratio + (mu - prior_mu) ** 2 / prior_std**2 - 1.0 - logvar + prior_logvar)
    return kl.sum(-1) if sum_last else kl


def kl_beta(
    a: torch.Tensor,
    b: torch.Tensor,
    prior_a: torch.Tensor | float,
    prior_b: torch.Tensor | float,
) -> torch.Tensor:
    """KL( Beta(a, b) || Beta(prior_a, prior_b) ), elementwise.

    = ln B(α₀, β₀) − ln B(a, b) + (a − α₀) ψ(a) + (b − β₀) ψ(b) + (α₀ − a + β₀ − b) ψ(a + b).
    """
    a = a.float().clamp_min(1e-4)
    b = b.float().clamp_min(1e-4)
    pa = torch.as_tensor(prior_a, dtype=torch.float32, device=a.device)
    pb = torch.as_tensor(prior_b, dtype=torch.float32, device=a.device)

    def log_beta_fn(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        return torch.lgamma(x) + torch.lgamma(y) - torch.lgamma(x + y)

    return (
        log_beta_fn(pa, pb)
        - log_beta_fn(a, b)
        + (a - pa) * torch.digamma(a)
        + (b - pb) * torch.digamma(b)
        + (pa - a + pb - b) * torch.digamma(a + b)
    )


def masked_sum(values: torch.Tensor, mask: torch.Tensor | None, dim: int = -1) -> torch.Tensor:
    """Σ_m mask_m · values_m over ``dim`` (mask = transparency z_t for particle terms)."""
    if mask is None:
        return values.sum(dim)
    return (values * mask).sum(dim)
