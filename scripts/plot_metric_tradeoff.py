#!/usr/bin/env python
"""Plots two metrics of recon result files against each other, one point per group (mean ± std over its
files, each file's test-set mean), e.g. FG-ARI (cubes + robot) against object recall for probes that trade
one for the other.

    .venv/bin/python scripts/plot_metric_tradeoff.py --x object_recall --y fg_ari --out tradeoff.png \\
        "preset=leaderboard/results/recon/cpu/mimicgen/3d-dlp-vc/seed*.json" \\
        "scale σ 1.0=docs/results/2026-12-25-fg-ari-ceiling/vc-scale1-seed*.json"

Each positional argument is ``LABEL=GLOB``; every file must be a result file with both metrics. Prints the
plotted numbers as a table, so the figure's points can be read without opening it.
"""

from __future__ import annotations

import argparse
import glob
import sys


def group_stats(files: list[str], x: str, y: str) -> dict[str, float]:
    """Mean and std of ``x`` and ``y`` over files, as the leaderboard computes them (``ddof=1``; 0 for one
    file)."""
    import numpy as np

    from dlp3d.eval.results import read_result

    xs, ys = [], []
    for f in files:
        m = read_result(f)["metrics"]  # verified: schema, format version, checksum
        for key in (x, y):
            if key not in m:
                raise SystemExit(f"{f}: no metric {key!r} (has {sorted(m)})")
        xs.append(m[x]["mean"])
        ys.append(m[y]["mean"])
    return {
        "n": len(files),
        "x": float(np.mean(xs)),
        "x_std": float(np.std(xs, ddof=1)) if len(xs) > 1 else 0.0,
        "y": float(np.mean(ys)),
        "y_std": float(np.std(ys, ddof=1)) if len(ys) > 1 else 0.0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("groups", nargs="+", help="LABEL=GLOB of result files")
    ap.add_argument("--x", default="object_recall", help="metric on the x axis (default object_recall)")
    ap.add_argument("--y", default="fg_ari", help="metric on the y axis (default fg_ari)")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--title", default=None)
    ap.add_argument("--xline", type=float, default=None, help="a dashed vertical line (e.g. a target)")
    ap.add_argument("--yline", type=float, default=None, help="a dashed horizontal line (e.g. a target)")
    a = ap.parse_args(argv)

    stats = {}
    for item in a.groups:
        if "=" not in item:
            ap.error(f"{item!r}: expected LABEL=GLOB")
        label, pattern = item.split("=", 1)
        files = sorted(glob.glob(pattern))
        if not files:
            ap.error(f"{label}: no file matches {pattern!r}")
        stats[label] = group_stats(files, a.x, a.y)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for label, s in stats.items():
        ax.errorbar(s["x"], s["y"], xerr=s["x_std"], yerr=s["y_std"], fmt="o", capsize=3)
        ax.annotate(
            f"{label} (n={s['n']})", (s["x"], s["y"]), textcoords="offset points", xytext=(5, 4), fontsize=8
        )
    if a.xline is not None:
        ax.axvline(a.xline, ls="--", color="grey", lw=1)
    if a.yline is not None:
        ax.axhline(a.yline, ls="--", color="grey", lw=1)
    ax.set_xlabel(a.x)
    ax.set_ylabel(a.y)
    if a.title:
        ax.set_title(a.title, fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(a.out, dpi=120)
    w = max(len(k) for k in stats)
    print(f"{'group':<{w}}  n  {a.x:>14}  {a.y:>14}", file=sys.stdout)
    for label, s in stats.items():
        print(f"{label:<{w}}  {s['n']}  {s['x']:.3f} ± {s['x_std']:.3f}  {s['y']:.3f} ± {s['y_std']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
