"""EC-Diffuser on particle tokens (LeRobot-style: configuration + modeling), with proprio and language tokens.

Importing it registers the ``ec-diffuser`` policy family (:mod:`dlp3d.core.policies`); it trains with the
shared policy trainer::

    from dlp3d.policy.ec_diffuser import ECDiffuserConfig, ECDiffuserPolicy, WindowSampler, train_policy
"""

from dlp3d.core.policies import PolicyTrainResult, load_policy, read_meta, save_policy, train_policy

from .configuration_ec_diffuser import (
    ACTION_WEIGHT_SLOTS,
    LR_SCHEDULES,
    PRESETS,
    TASK_HORIZONS,
    ECDiffuserConfig,
    PolicyTrainConfig,
    get_policy_preset,
    horizon_for_task,
    lr_at,
)
from .evaluation import action_fit
from .modeling_ec_diffuser import ECDiffuserPolicy, PINTDenoiser, Plan, cosine_beta_schedule
from .normalization import TokenNormalizer
from .windows import WindowSampler

KIND = ECDiffuserPolicy.name

__all__ = [
    "ACTION_WEIGHT_SLOTS",
    "LR_SCHEDULES",
    "lr_at",
    "PRESETS",
    "TASK_HORIZONS",
    "ECDiffuserConfig",
    "PolicyTrainConfig",
    "get_policy_preset",
    "horizon_for_task",
    "ECDiffuserPolicy",
    "PINTDenoiser",
    "action_fit",
    "Plan",
    "cosine_beta_schedule",
    "TokenNormalizer",
    "KIND",
    "PolicyTrainResult",
    "load_policy",
    "read_meta",
    "save_policy",
    "train_policy",
    "WindowSampler",
]
