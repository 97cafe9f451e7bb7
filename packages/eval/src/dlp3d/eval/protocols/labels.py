"""What a result file records so that the leaderboard can label and group it from the file alone.

The leaderboard must not ask today's presets what a result ran with: a row would then change its label
whenever a preset changes, and the leaderboard would depend on the protocols that call it. So every protocol
writes two fields into each result file when it evaluates (:func:`label_fields`):

* ``preset_drift``: ``key=value`` (the result's values) for every training-relevant field where the run's
  config differs from its preset, the preset taken with the overrides the protocol itself gives every job of
  that dataset and setting (:func:`~dlp3d.eval.protocols.recon.dataset_overrides`,
  :func:`~dlp3d.eval.protocols.ablate.setting_overrides`; for policies the suite preset and the policy's
  preset, :func:`~dlp3d.eval.protocols.policy.policy_config_drift`). What is left are the user's ``--set``
  overrides, by their effect. ``None`` where no preset could be built to compare with.
* ``config_key``: a hash of what the run computed (:func:`config_key`): its config without the fields that
  only say how it executed or where its data lives, without the seed (the axis results are averaged over)
  and without fields at their ``compat`` value (a field added later leaves older configs' keys alone). Two
  results with one label but different keys come from different preset versions and are never averaged.

:func:`record_label_fields` computes the same two fields for a result file that predates them, from the
config it recorded (``scripts/migrate_result_labels.py`` adds them to such files once).
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from dlp3d.core.train.config import RESULT_INVARIANT_FIELDS

__all__ = ["RUNTIME_KEYS", "config_key", "label_fields", "policy_label_fields", "record_label_fields"]


#: Not compared and not keyed: what the protocol's stale check ignores too (how a run executed, where its
#: data lives), and the seed.
RUNTIME_KEYS = RESULT_INVARIANT_FIELDS | {"train.seed"}


def config_key(
    config: dict[str, Any],
    compat: dict[str, Any],
    ignore: frozenset[str],
    n: int = 12,
    renamed: dict[str, str | tuple[str, ...]] | None = None,
) -> str:
    """Short hash of a nested config dict's flattened fields, without the ``ignore`` keys and without fields
    at their ``compat`` value (:func:`dlp3d.core.config.compat_values`); the ``renamed`` fields
    (:func:`dlp3d.core.config.renamed_fields`; ``config`` has their current names) are keyed under their
    former names, so a rename leaves every key alone."""
    from dlp3d.core.config import flatten_config, former_names

    flat = flatten_config(json.loads(json.dumps(config)))
    kept = {k: v for k, v in flat.items() if k not in ignore and not (k in compat and v == compat[k])}
    kept = former_names(kept, renamed or {})
    blob = json.dumps(kept, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:n]


def _drift(was: dict[str, Any], now: dict[str, Any], ignore: frozenset[str], compat: dict[str, Any]) -> list:
    from dlp3d.core.config import config_diff

    changed = config_diff(json.loads(json.dumps(was)), json.loads(json.dumps(now)), ignore, compat)
    return [f"{k}={json.dumps(v)}" for k, (v, _) in changed.items()]


def _protocol_overrides(protocol: str, dataset: str, preset: str, setting: str) -> list[str]:
    """The overrides the protocol gives every job of ``dataset`` (and of an ablation's ``setting``)."""
    from .ablate import setting_overrides
    from .recon import dataset_overrides

    over = list(dataset_overrides(dataset, preset))
    if protocol.startswith("ablate/"):
        try:
            over += setting_overrides(protocol.split("/", 1)[1], setting, dataset, preset)
        except KeyError:  # an ablation or setting this checkout does not have
            pass
    return over


def label_fields(
    config: dict[str, Any], *, protocol: str, dataset: str, preset: str, setting: str = ""
) -> dict[str, Any]:
    """``{"preset_drift", "config_key"}`` of a recon or ablation result whose run config is ``config`` (a
    ``RunConfig.to_dict()``, today's or a stored one with former field names), compared with ``preset`` on
    ``dataset`` as this checkout builds it."""
    from dlp3d.core.config import compat_values, renamed_fields, upgrade_dict
    from dlp3d.core.presets import get_run_config
    from dlp3d.core.train.config import run_config_template

    template = run_config_template(config)
    renamed = renamed_fields(template) if template is not None else {}
    if template is not None:
        config = upgrade_dict(template, config)
    compat: dict[str, Any] = {}
    drift: list[str] | None = None
    try:
        over = _protocol_overrides(protocol, dataset, preset, setting)
        now = get_run_config(config["model_name"], dataset, preset, over)
    except Exception:  # noqa: BLE001 — any failure means "no preset to compare with"
        now = None
    if now is not None:
        compat = compat_values(now)
        drift = _drift(config, now.to_dict(), RUNTIME_KEYS, compat)
    return {"preset_drift": drift, "config_key": config_key(config, compat, RUNTIME_KEYS, renamed=renamed)}


def policy_label_fields(config: dict[str, Any], *, method: str, preset: str, task: str) -> dict[str, Any]:
    """``{"preset_drift", "config_key"}`` of a policy result whose config is ``config``
    (``{"suite_preset", "policy", "train"}``), compared with ``preset``'s policy and suite preset."""
    from dlp3d.core.config import compat_values
    from dlp3d.core.train.config import EXECUTION_FIELDS

    from .policy import data_fields, get_suite_preset, policy_config_drift, policy_configs

    drift = policy_config_drift({"config": config, "method": method}, preset, task)
    try:
        model, train = policy_configs(method, preset, task)
        compat = {
            **compat_values(train, "train."),
            **compat_values(get_suite_preset(preset), "suite_preset."),
            **compat_values(model, "policy."),
        }
    except Exception:  # noqa: BLE001 — unknown method or preset: key the raw fields
        compat = {}
    keyed = {k: v for k, v in config.items() if k != "policy" or v}  # an unrecorded policy: the rest
    ignore = EXECUTION_FIELDS | data_fields(method)  # what the drift ignores too
    return {"preset_drift": drift, "config_key": config_key(keyed, compat, ignore)}


def record_label_fields(rec: dict[str, Any]) -> dict[str, Any]:
    """The two fields for an existing result record, from its recorded config and this checkout's presets;
    ``{}`` where the record has no config to label (the leaderboard then shows its recorded overrides)."""
    cfg = rec.get("config")
    if not isinstance(cfg, dict) or "train" not in cfg:
        return {}
    if rec.get("protocol") == "policy":
        method = rec.get("method") or ""
        return policy_label_fields(cfg, method=method, preset=rec["preset"], task=rec["dataset"])
    if "model_name" not in cfg:
        return {}
    return label_fields(
        cfg,
        protocol=str(rec.get("protocol", "")),
        dataset=rec["dataset"],
        preset=rec["preset"],
        setting=rec.get("setting", ""),
    )
