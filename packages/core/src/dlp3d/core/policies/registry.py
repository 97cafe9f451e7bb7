"""Registry of policy families by name (the ``run_config.kind`` of their checkpoints).

A family registers its :class:`~dlp3d.core.policies.base.BasePolicy` subclass once, when its package is
imported, and declares that package as an entry point of the group ``dlp3d.policies`` in its
``pyproject.toml`` (:mod:`dlp3d.core.plugins`), which this registry loads on first use::

    register_policy(ECDiffuserPolicy)
"""

from __future__ import annotations

from .base import BasePolicy

__all__ = ["register_policy", "get_policy_class", "list_policies", "UnknownPolicyError"]

_POLICIES: dict[str, type[BasePolicy]] = {}
_REQUIRED = ("name", "label", "config_class", "train_config_class", "windows_class")


class UnknownPolicyError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message
        return str(self.args[0])


def register_policy(cls: type[BasePolicy]) -> type[BasePolicy]:
    """Registers ``cls`` under ``cls.name`` (a class decorator); registering a name again replaces it."""
    if not (isinstance(cls, type) and issubclass(cls, BasePolicy)):
        raise TypeError(f"register_policy: {cls!r} is not a BasePolicy subclass")
    missing = [a for a in _REQUIRED if not hasattr(cls, a)]
    if missing:
        raise TypeError(f"register_policy: {cls.__name__} does not declare {missing}")
    if not callable(getattr(cls.config_class, "preset", None)):
        raise TypeError(
            f"register_policy: {cls.config_class.__name__} has no preset(name, horizon, n_exe_steps)"
        )
    _POLICIES[cls.name] = cls
    return cls


def _ensure_registered() -> None:
    """Loads every installed ``dlp3d.policies`` entry point (the packages that define policy families)."""
    from dlp3d.core.plugins import load_plugins

    load_plugins("dlp3d.policies")


def get_policy_class(name: str) -> type[BasePolicy]:
    """The family registered as ``name``; :class:`UnknownPolicyError` naming the registered ones otherwise."""
    if name not in _POLICIES:
        _ensure_registered()
    try:
        return _POLICIES[name]
    except KeyError:
        from dlp3d.core.plugins import missing_plugins_hint

        raise UnknownPolicyError(
            f"unknown policy family {name!r}; registered: {list_policies()} (a family registers itself when "
            "its package is imported; packages declare it as a `dlp3d.policies` entry point)"
            + missing_plugins_hint("dlp3d.policies")
        ) from None


def list_policies() -> list[str]:
    _ensure_registered()
    return sorted(_POLICIES)
