"""The result-file schema shared by every protocol (``recon``, ``ablate``, ``policy``) and the leaderboard.

One JSON file per (protocol, dataset, method, setting, seed, preset), written atomically and checksummed. The
leaderboard is regenerated from these files only: what labels and groups a row (``preset_drift``,
``config_key``; :mod:`dlp3d.eval.protocols.labels`) is written here when the result is evaluated.
Schema (``format_version`` 1)::

    {
      "schema": "dlp3d.result",            # marks a result file
      "format_version": 1,
      "protocol": "recon" | "ablate/<name>" | "policy",
      "table": "recon_rgb_voxels",         # paper table id (paper_results.csv `table`), or "extra_*"
      "dataset": "generic-shapes-rgb",     # our dataset (or policy task) name
      "paper_dataset": "GenericShapes",    # the paper's name for it (paper_results.csv `dataset_or_task`)
      "method": "3d-dlp-vc",               # our model name
      "paper_method": "3D-DLP-VC",         # the paper's name (paper_results.csv `method`)
      "setting": "",                       # ablation setting (paper_results.csv `setting`), "" otherwise
      "seed": 0,
      "preset": "smoke" | "cpu" | "paper",
      "metrics": {"<name>": {"mean": float|null, "std": float|null, "n": int, "n_nan": int}},
      "per_sample": {"<name>": [float|null, ...]},   # one value per test sample (or per rollout), in order
      "higher_is_better": {"<name>": bool},
      "split": "test", "num_samples": int,
      "config": {...},  "config_hash": "…",          # the full run config and its hash
      "overrides": ["key=value", ...],               # the overrides the job was given
      "preset_drift": ["key=value", ...] | null,     # where the config differed from its preset when it
                                                     # was evaluated (null: no preset to compare with)
      "config_key": "…",                             # hash of what the run computed (seed, execution and
                                                     # data-location fields left out)
      "data_checksum": "…" | null,                   # manifest checksum of the evaluated data (null: none)
      "checkpoint": "…",                             # checkpoint directory, relative to the result root
      "git_revision": "…", "hardware": {...},         # the evaluating code's revision; see hardware_info()
      "train_git_revision": "…" | null,              # the revision that wrote the checkpoint (optional;
                                                     # differs from git_revision when a result re-evaluates)
      "wall_time_s": {"train": float, "eval": float, "total": float,  # seconds of this invocation
                      "train_cumulative": float | null},  # the checkpoint's training time over all resumes
      "date": "YYYY-MM-DD",                          # UTC day the result was produced
      "extra": {...},                                # protocol-specific (e.g. the recording path)
      "sha256": "…"                                  # SHA-256 of the canonical JSON of everything else
    }

Per-sample NaN (e.g. masked PSNR of a sample without occupied voxels) is stored as ``null`` and counted in
``n_nan``; ``mean``/``std`` are over the finite values (``std`` with ``ddof=0`` over samples).
"""

from __future__ import annotations

import datetime
import functools
import json
import math
import os
import platform
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dlp3d.core.io import CorruptFileError, atomic_write_text, read_json, sha256_bytes

__all__ = [
    "SCHEMA",
    "FORMAT_VERSION",
    "result_path",
    "summarize",
    "make_result",
    "write_result",
    "read_result",
    "iter_results",
    "hardware_info",
    "git_revision",
    "checkpoint_revision",
    "today",
]

SCHEMA = "dlp3d.result"
FORMAT_VERSION = 1
REQUIRED = (
    "protocol",
    "table",
    "dataset",
    "paper_dataset",
    "method",
    "paper_method",
    "setting",
    "seed",
    "preset",
    "metrics",
    "per_sample",
)


def _safe(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_.=" else "_" for c in str(s)) or "_"


def result_path(
    root: str | os.PathLike, protocol: str, dataset: str, method: str, setting: str, seed: int, preset: str
) -> Path:
    """``<root>/results/<protocol>/<preset>/<dataset>/<method>[@<setting>]/seed<N>.json``."""
    name = _safe(method) + (f"@{_safe(setting)}" if setting else "")
    parts = [_safe(p) for p in protocol.split("/")]
    return Path(root, "results", *parts, _safe(preset), _safe(dataset), name, f"seed{int(seed)}.json")


def _clean(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def summarize(values: Any) -> dict[str, Any]:
    """``{"mean", "std", "n", "n_nan"}`` of per-sample values (NaN/inf excluded from mean and std)."""
    a = np.asarray(values, dtype=np.float64).reshape(-1)
    fin = a[np.isfinite(a)]
    return {
        "mean": _clean(fin.mean()) if fin.size else None,
        "std": _clean(fin.std()) if fin.size else None,
        "n": int(a.size),
        "n_nan": int(a.size - fin.size),
    }


@functools.cache
def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def hardware_info(device: str | None = None) -> dict[str, Any]:
    """CPU model, logical CPUs, torch threads and version, and the GPU if one was used."""
    import torch

    info: dict[str, Any] = {
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "device": device or "cpu",
    }
    if device and device.startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    return info


def git_revision() -> str | None:
    """The source tree's git commit (``-dirty`` if modified), or None outside a checkout."""
    from dlp3d.core.train.checkpoint import git_revision as _rev

    return _rev()


def today() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d")


def checkpoint_revision(checkpoint: str | os.PathLike) -> str | None:
    """The git revision recorded in a checkpoint's ``config.json`` (the code that trained it), or None."""
    from dlp3d.core.train.checkpoint import verify_checkpoint

    return verify_checkpoint(checkpoint).get("git_revision")


def make_result(
    *,
    protocol: str,
    table: str,
    dataset: str,
    paper_dataset: str,
    method: str,
    paper_method: str,
    setting: str,
    seed: int,
    preset: str,
    per_sample: dict[str, Any],
    higher_is_better: dict[str, bool],
    **fields: Any,
) -> dict[str, Any]:
    """A result record (see the module docstring); ``per_sample`` maps metric name → values (any array)."""
    ps = {
        k: [_clean(v) for v in np.asarray(vals, dtype=np.float64).reshape(-1).tolist()]
        for k, vals in sorted(per_sample.items())
    }
    rec: dict[str, Any] = {
        "schema": SCHEMA,
        "format_version": FORMAT_VERSION,
        "protocol": protocol,
        "table": table,
        "dataset": dataset,
        "paper_dataset": paper_dataset,
        "method": method,
        "paper_method": paper_method,
        "setting": setting,
        "seed": int(seed),
        "preset": preset,
        "metrics": {k: summarize([np.nan if x is None else x for x in v]) for k, v in ps.items()},
        "per_sample": ps,
        "higher_is_better": {k: bool(higher_is_better.get(k, True)) for k in ps},
        "git_revision": git_revision(),
        "hardware": hardware_info(),
        "date": today(),
    }
    rec.update(fields)
    return rec


def _canonical(rec: dict[str, Any]) -> bytes:
    body = {k: v for k, v in rec.items() if k != "sha256"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def write_result(path: str | os.PathLike, rec: dict[str, Any]) -> Path:
    """Validates and writes ``rec`` atomically with its checksum; returns the path."""
    missing = [k for k in REQUIRED if k not in rec]
    if missing:
        raise ValueError(f"result record lacks required field(s) {missing}")
    rec = dict(rec)
    rec["sha256"] = sha256_bytes(_canonical(rec))
    path = Path(path)
    atomic_write_text(path, json.dumps(rec, indent=1, sort_keys=True, allow_nan=False) + "\n")
    return path


def read_result(path: str | os.PathLike) -> dict[str, Any]:
    """Reads and verifies one result file (:class:`CorruptFileError` on a bad, foreign or altered file)."""
    path = Path(path)
    rec = read_json(path)
    if not isinstance(rec, dict) or rec.get("schema") != SCHEMA:
        raise CorruptFileError(path, f'not a dlp3d result file (no "schema": "{SCHEMA}")')
    if rec.get("format_version") != FORMAT_VERSION:
        raise CorruptFileError(
            path,
            f"result format_version {rec.get('format_version')!r}, expected {FORMAT_VERSION}",
            "re-run the protocol that produced it",
        )
    if rec.get("sha256") != sha256_bytes(_canonical(rec)):
        raise CorruptFileError(
            path,
            "checksum mismatch (the file was edited or damaged)",
            "delete it and re-run the protocol; it will recompute this result",
        )
    return rec


def iter_results(root: str | os.PathLike, *, strict: bool = True) -> Iterator[tuple[Path, dict[str, Any]]]:
    """Every result file under ``root`` (sorted by path). ``strict=False`` skips bad files with a warning."""
    import warnings

    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"results directory {root} does not exist")
    for p in sorted(root.rglob("*.json")):
        if p.name.startswith("."):
            continue
        try:
            head = read_json(p)
        except CorruptFileError:
            if strict:
                raise
            warnings.warn(f"skipping unreadable {p}", stacklevel=2)
            continue
        if not isinstance(head, dict) or head.get("schema") != SCHEMA:
            continue  # other JSON (configs, checkpoints) living next to the results
        try:
            yield p, read_result(p)
        except CorruptFileError:
            if strict:
                raise
            warnings.warn(f"skipping corrupt result {p}", stacklevel=2)
