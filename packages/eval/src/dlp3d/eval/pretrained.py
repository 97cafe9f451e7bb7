"""Packaging a finished run as a pretrained checkpoint: the provenance that goes into its manifest.

Why: a packaged checkpoint must say how to reproduce it and what it scored, and those claims must come from
the run itself. :func:`pack_run` reads the run's result file (verified:
:func:`dlp3d.eval.results.read_result`), checks that it scored *this* checkpoint (same config up to
execution fields and data folder, same step, same data checksum), derives the command that reproduces the
training from the result's protocol, preset, seed and overrides, and hands that to
:func:`dlp3d.core.pretrained.pack_pretrained`, which copies the trainer's files and writes the checksummed
manifest atomically.
"""

from __future__ import annotations

import os
import shlex
from pathlib import Path
from typing import Any

__all__ = ["training_command", "result_provenance", "pack_run"]


def training_command(rec: dict[str, Any]) -> str:
    """The ``dlp3d-eval`` command that trains the checkpoint a result file scored (one seed); recorded
    overrides with a field's former name are given its current name."""
    from dlp3d.core.config import upgrade_override
    from dlp3d.core.train.config import run_config_template

    from .protocols.recon import dataset_overrides

    proto, ds, method, preset, seed = (
        rec["protocol"],
        rec["dataset"],
        rec["method"],
        rec["preset"],
        rec["seed"],
    )
    auto = set(dataset_overrides(ds, preset))  # the protocol adds these itself
    sets = [o for o in rec.get("overrides") or [] if o not in auto]
    template = run_config_template({"model_name": method})  # None (no renames) for an unregistered method
    sets = [upgrade_override(template, o) for o in sets]
    one_seed = ["--preset", preset, "--seeds", "1", "--seed-offset", str(seed)]
    if proto == "recon":
        cmd = ["dlp3d-eval", "recon", "--dataset", ds, "--methods", method, *one_seed]
    elif proto.startswith("ablate/"):
        cmd = ["dlp3d-eval", "ablate", "--ablation", proto.split("/", 1)[1], *one_seed]
    else:
        cmd = ["dlp3d-eval", "train", "--model", method, "--dataset", ds, "--preset", preset]
        sets = [*sets, f"train.seed={seed}"]
    root = ((rec.get("config") or {}).get("data") or {}).get("root")
    # smoke: <out>/data, implied by the command's --out; ./data (however spelled) is the default
    if root is not None and preset != "smoke" and not _is_default_root(root):
        cmd += ["--data-root", str(root)]
    for s in sets:
        cmd += ["--set", s]
    return shlex.join(cmd)


def _is_default_root(root: str) -> bool:
    """``root`` is ./data of the working directory (an absolute spelling of the default data root)."""
    try:
        return Path(root).resolve() == (Path.cwd() / "data").resolve()
    except OSError:
        return False


def _check_match(rec: dict[str, Any], meta: dict[str, Any], result_file: Path, ckpt: Path) -> None:
    from dlp3d.core.config import config_diff
    from dlp3d.core.train.config import RESULT_INVARIANT_FIELDS, upgrade_run_dict

    problems = []
    if isinstance(rec.get("config"), dict):
        was, now = upgrade_run_dict(rec["config"]), upgrade_run_dict(meta["run_config"])
        diff = config_diff(was, now, RESULT_INVARIANT_FIELDS)
        if diff:
            problems.append("config differs in " + ", ".join(list(diff)[:4]))
    steps = (rec.get("extra") or {}).get("train_steps")
    if steps is not None and int(steps) != int(meta["step"]):
        problems.append(f"it scored step {steps}, the checkpoint is step {meta['step']}")
    trained_on = (meta.get("dataset_info") or {}).get("data_checksum")
    if rec.get("data_checksum") and trained_on and rec["data_checksum"] != trained_on:
        problems.append("it was evaluated on other data (data checksum differs)")
    if problems:
        raise ValueError(f"{result_file} is not a result of {ckpt}: " + "; ".join(problems))


def result_provenance(rec: dict[str, Any], result_file: Path) -> dict[str, Any]:
    """The manifest's ``result`` block: where the numbers come from and the numbers themselves."""
    return {
        "file": str(result_file),
        "sha256": rec.get("sha256"),
        "protocol": rec["protocol"],
        "split": rec.get("split"),
        "num_samples": rec.get("num_samples"),
        "metrics": rec["metrics"],
        "higher_is_better": rec.get("higher_is_better", {}),
        "git_revision": rec.get("git_revision"),
        "data_checksum": rec.get("data_checksum"),
        "date": rec.get("date"),
    }


def pack_run(
    run: str | os.PathLike,
    result: str | os.PathLike,
    name: str,
    *,
    command: str | None = None,
    root: str | os.PathLike | None = None,
    overwrite: bool = False,
) -> Path:
    """Packs the checkpoint of ``run`` (run folder or ``step_*`` folder) scored by the result file ``result``
    as pretrained ``name``; returns the written folder. ``command`` overrides the derived training command."""
    from dlp3d.core.pretrained import pack_pretrained
    from dlp3d.core.train.checkpoint import resolve_checkpoint, verify_checkpoint

    from .results import read_result

    result_file = Path(result)
    rec = read_result(result_file)
    ckpt = resolve_checkpoint(run)
    meta = verify_checkpoint(ckpt)
    _check_match(rec, meta, result_file, ckpt)
    provenance = {
        "training_command": command or training_command(rec),
        "data_checksum": (meta.get("dataset_info") or {}).get("data_checksum") or rec.get("data_checksum"),
        "result": result_provenance(rec, result_file),
    }
    return pack_pretrained(ckpt, name, provenance=provenance, root=root, overwrite=overwrite)
