"""Policies: the interface every policy family implements, their registry, checkpoints and the one trainer.

    from dlp3d.core.policies import BasePolicy, register_policy, get_policy_class, train_policy, load_policy

A family (EC-Diffuser in ``dlp3d.policy``, EquiDiff in ``dlp3d.baselines``) subclasses :class:`BasePolicy`
and registers itself when its package is imported; core imports neither.
"""

from .base import BasePolicy, PolicyWindows
from .checkpoint import load_policy, read_meta, save_policy
from .registry import UnknownPolicyError, get_policy_class, list_policies, register_policy
from .train_config import BasePolicyTrainConfig
from .trainer import PolicyTrainResult, train_policy

__all__ = [
    "BasePolicy",
    "BasePolicyTrainConfig",
    "PolicyWindows",
    "load_policy",
    "read_meta",
    "save_policy",
    "UnknownPolicyError",
    "get_policy_class",
    "list_policies",
    "register_policy",
    "PolicyTrainResult",
    "train_policy",
]
