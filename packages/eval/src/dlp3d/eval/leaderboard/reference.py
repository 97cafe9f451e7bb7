"""The committed leaderboard's numbers for one trained configuration, to print next to a fresh measurement.

Why: ``dlp3d-eval pretrained eval`` (and the quickstart) put what a checkpoint scores on new scenes beside
what the committed result files (``leaderboard/results/``) say the same configuration scored, so a newcomer
can see the two agree. Only ``recon`` results of the same dataset, method and preset count; those trained
with the same config as the checkpoint (seed, data folder and execution fields aside) are preferred, else
those on the same data config (another model or training config), else every result of that preset;
:attr:`Reference.match` says which.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Reference", "committed_reference", "default_results_dir"]


@dataclass
class Reference:
    """Mean ± std over seeds of the matching committed results (empty ``metrics``: none match)."""

    results_dir: Path
    metrics: dict[str, tuple[float, float, int]] = field(default_factory=dict)  # mean, std, n seeds
    files: list[Path] = field(default_factory=list)
    match: str = "none"  # "same config" | "same data config" | "same preset" | "none"


def default_results_dir() -> Path:
    """``<checkout>/leaderboard/results`` next to the installed code, else ``./leaderboard/results``."""
    here = Path(__file__).resolve()
    if len(here.parents) > 6 and (here.parents[6] / "leaderboard" / "results").is_dir():
        return here.parents[6] / "leaderboard" / "results"  # <repo>/packages/eval/src/dlp3d/eval/leaderboard
    return Path("leaderboard", "results")


def _same_config(a: dict[str, Any], b: dict[str, Any]) -> bool:
    from dlp3d.core.config import config_diff
    from dlp3d.core.train.config import RESULT_INVARIANT_FIELDS, upgrade_run_dict

    ignore = frozenset(RESULT_INVARIANT_FIELDS) | {"train.seed", "root"}  # "root": a bare data block
    return not config_diff(upgrade_run_dict(a), upgrade_run_dict(b), ignore)


def committed_reference(
    run_config: dict[str, Any], results_dir: str | os.PathLike | None = None
) -> Reference:
    """The committed recon results matching ``run_config`` (a checkpoint's run config as a dict)."""
    from ..results import iter_results

    root = Path(results_dir) if results_dir is not None else default_results_dir()
    ref = Reference(root)
    if not root.is_dir():
        return ref
    dataset, method, preset = (
        run_config["data"]["dataset"],
        run_config["model_name"],
        run_config.get("preset"),
    )
    cands = [
        (p, r)
        for p, r in iter_results(root, strict=False)
        if r.get("protocol") == "recon"
        and r["dataset"] == dataset
        and r["method"] == method
        and r["preset"] == preset
        and not r.get("setting")
    ]
    with_cfg = [(p, r) for p, r in cands if isinstance(r.get("config"), dict)]
    same = [(p, r) for p, r in with_cfg if _same_config(r["config"], run_config)]
    same_data = [(p, r) for p, r in with_cfg if _same_config(r["config"].get("data", {}), run_config["data"])]
    for match, chosen in (("same config", same), ("same data config", same_data), ("same preset", cands)):
        if chosen:
            ref.match = match
            break
    else:
        return ref
    ref.files = [p for p, _ in chosen]
    names = sorted({m for _, r in chosen for m in r["metrics"]})
    for m in names:
        vals = np.asarray(
            [r["metrics"][m]["mean"] for _, r in chosen if r["metrics"].get(m, {}).get("mean") is not None],
            dtype=np.float64,
        )
        if vals.size:
            ref.metrics[m] = (
                float(vals.mean()),
                float(vals.std(ddof=1)) if vals.size > 1 else 0.0,
                int(vals.size),
            )
    return ref
