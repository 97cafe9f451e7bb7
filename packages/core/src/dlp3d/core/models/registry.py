"""Registry of reconstruction models, by the names the CLI and protocols use.

A model package registers each model once at import time, and declares the registering module as an entry
point of the group ``dlp3d.models`` (:mod:`dlp3d.core.plugins`), which this registry loads on first use::

    register_model("3d-dlp-vc", DLP3DVCConfig, build_fn, presets_fn, kinds=("voxels",))

``build_fn(model_cfg, dataset_info) -> nn.Module`` and
``presets_fn(preset: str, dataset: str) -> RunConfig``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["ModelEntry", "register_model", "get_model_entry", "list_models", "UnknownModelError"]


class UnknownModelError(KeyError):
    def __str__(self) -> str:  # KeyError quotes its message; we want plain text
        return str(self.args[0])


@dataclass(frozen=True)
class ModelEntry:
    name: str
    config_cls: type
    build: Callable[..., Any]
    presets: Callable[[str, str], Any]
    kinds: tuple[str, ...]  # dataset kinds the model accepts: "voxels", "rgbd"
    summary: str = ""


_MODELS: dict[str, ModelEntry] = {}


def register_model(
    name: str,
    config_cls: type,
    build: Callable[..., Any],
    presets: Callable[[str, str], Any],
    kinds: tuple[str, ...],
    summary: str = "",
) -> None:
    _MODELS[name] = ModelEntry(name, config_cls, build, presets, tuple(kinds), summary)


def _ensure_all_registered() -> None:
    """Loads every installed ``dlp3d.models`` entry point (core's own models and the packages above it)."""
    from dlp3d.core.plugins import load_plugins

    load_plugins("dlp3d.models")


def get_model_entry(name: str) -> ModelEntry:
    if name not in _MODELS:
        _ensure_all_registered()
    if name not in _MODELS:
        from dlp3d.core.plugins import missing_plugins_hint

        raise UnknownModelError(
            f"unknown model {name!r}; available: {', '.join(list_models()) or 'none'}"
            + missing_plugins_hint("dlp3d.models")
        )
    return _MODELS[name]


def list_models() -> list[str]:
    _ensure_all_registered()
    return sorted(_MODELS)
