"""Named run presets: ``get_run_config(model, dataset, preset, overrides)``.

Each registered model supplies ``presets(preset, dataset) -> RunConfig`` (see
:mod:`dlp3d.core.models.registry`); this module validates the names, fills in ``model_name``/``preset``/
``data.dataset`` and applies ``key=value`` overrides such as ``train.steps=100`` or ``model.n_particles=16``
(values parsed as JSON when possible). ``data.options.<key>=<value>`` adds or changes a ``load_dataset``
option.
"""

from __future__ import annotations

import json
from dataclasses import replace

from dlp3d.core.config import ConfigError, apply_overrides
from dlp3d.core.train.config import RunConfig

__all__ = ["PRESETS", "list_presets", "get_run_config"]

PRESETS: dict[str, str] = {
    "smoke": "seconds on a CPU: tiny grids and networks, a handful of steps (tests, CI)",
    "cpu": "a scaled-down model that trains to a usable result in 15-30 minutes on 2 CPU cores",
    "paper": "the paper's hyperparameter table for the dataset (64^3 grids; meant for a GPU)",
}


def list_presets() -> list[str]:
    """The preset names, in order of cost."""
    return list(PRESETS)


def get_run_config(
    model_name: str, dataset: str, preset: str, overrides: list[str] | None = None
) -> RunConfig:
    """The run config of ``model_name`` on ``dataset`` at ``preset``, with ``overrides`` applied.

    Raises :class:`dlp3d.core.config.ConfigError` naming the unknown model/preset or the bad field.
    """
    from dlp3d.core.models.registry import UnknownModelError, get_model_entry

    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; available: {', '.join(PRESETS)}")
    try:
        entry = get_model_entry(model_name)
    except UnknownModelError as e:
        raise ConfigError(str(e)) from None
    from dlp3d.core.data.registry import get_dataset_spec

    try:
        spec = get_dataset_spec(dataset)
    except KeyError as e:
        raise ConfigError(str(e.args[0])) from None
    if spec.kind not in entry.kinds:
        raise ConfigError(
            f"model {model_name!r} trains on {' or '.join(entry.kinds)} datasets; "
            f"{dataset!r} is {spec.kind!r}"
        )
    cfg = entry.presets(preset, dataset)
    if not isinstance(cfg, RunConfig):
        raise TypeError(
            f"presets() of model {model_name!r} returned {type(cfg).__name__}, expected RunConfig"
        )
    cfg = replace(cfg, model_name=model_name, preset=preset, data=replace(cfg.data, dataset=dataset))
    return apply_run_overrides(cfg, overrides or [])


def apply_run_overrides(cfg: RunConfig, overrides: list[str]) -> RunConfig:
    """``key=value`` overrides on a RunConfig (``data.options.<key>`` may introduce a new option)."""
    plain, options = [], {}
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise ConfigError(f"override {item!r}: expected key=value")
        if key.startswith("data.options."):
            try:
                options[key.removeprefix("data.options.")] = json.loads(raw)
            except json.JSONDecodeError:
                options[key.removeprefix("data.options.")] = raw
        else:
            plain.append(item)
    if options:
        cfg = replace(cfg, data=replace(cfg.data, options={**cfg.data.options, **options}))
    if plain:
        cfg = apply_overrides(cfg, plain)
    return cfg
