"""Registry of reconstruction models, by the names the CLI and protocols use.

A model package registers each model once at import time::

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
    # Importing the packages registers their models. Baselines are optional for core users.
    import importlib

    for mod in ("dlp3d.core.models.zoo", "dlp3d.baselines"):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name is None or not mod.startswith(e.name):
                raise


def get_model_entry(name: str) -> ModelEntry:
    if name not in _MODELS:
        _ensure_all_registered()
    if name not in _MODELS:
        raise UnknownModelError(f"unknown model {name!r}; available: {', '.join(list_models())}")
    return _MODELS[name]


def list_models() -> list[str]:
    _ensure_all_registered()
    return sorted(_MODELS)
