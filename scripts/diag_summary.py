#!/usr/bin/env python
"""Prints a run's per-label particle diagnostics over training, to judge a probe early.

Reads ``<run>/metrics.jsonl`` (train rows with ``diag/<group>/{fg,m_bg,sel}`` and ``diag/on``, written by
models with a ``diagnostics`` method; see ``dlp3d.core.models.voxel.diagnostics``) and prints one line per
logged step (every ``--every``-th): per label group the particle coverage ``fg``, the background mask
``m_bg`` and the share of selected particles on it (``sel``), and the particles on. Dead particles show as
``fg`` ≈ 0 and ``m_bg`` ≈ 1 on the objects by step 200–300.

    python scripts/diag_summary.py runs/probe-a [--every 4] [--groups object1 object2 robot table]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def rows(run: Path) -> list[dict]:
    f = run / "metrics.jsonl"
    if not f.exists():
        raise SystemExit(f"{f}: no such file (is {run} a `dlp3d-eval train` run folder?)")
    out = []
    for line in f.read_text().splitlines():
        r = json.loads(line)
        if r.get("split") == "train" and any(k.startswith("diag/") for k in r):
            out.append(r)
    return out


def summary(run: Path, every: int = 1, groups: list[str] | None = None) -> str:
    rs = rows(run)
    if not rs:
        return f"{run}: no diagnostics rows (the dataset has no instance labels, or the model logs none)"
    if groups is None:
        groups = sorted({k.split("/")[1] for r in rs for k in r if k.count("/") == 2} - {"empty"})
    head = ["step", "rec"] + [f"{g}:{s}" for g in groups for s in ("fg", "m_bg", "sel")] + ["empty:fg", "on"]
    lines = ["  ".join(f"{h:>12}" for h in head)]
    for r in rs[::every]:
        vals = [r["step"], r.get("rec", float("nan"))]
        vals += [r.get(f"diag/{g}/{s}", float("nan")) for g in groups for s in ("fg", "m_bg", "sel")]
        vals += [r.get("diag/empty/fg", float("nan")), r.get("diag/on", float("nan"))]
        lines.append("  ".join(f"{v:>12.4g}" if isinstance(v, float) else f"{v:>12}" for v in vals))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="a `dlp3d-eval train` run folder (holds metrics.jsonl)")
    p.add_argument("--every", type=int, default=1, help="print every N-th logged row (default 1)")
    p.add_argument("--groups", nargs="+", default=None, help="label groups to show (default: all logged)")
    a = p.parse_args(argv)
    print(summary(a.run, a.every, a.groups))
    return 0


if __name__ == "__main__":
    sys.exit(main())
