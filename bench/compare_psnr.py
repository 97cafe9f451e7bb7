"""Paired comparison of a metric (default masked PSNR) between `dlp3d-eval recon` result files: each file's
mean, and for every pair the mean per-test-sample difference with its standard error (the files must score
the same test split, sample for sample).

    python bench/compare_psnr.py NAME=RESULT.json NAME=RESULT.json [...] [--metric masked_psnr]

Used for the bf16-vs-fp32 accuracy check of bench/README.md (same seed, same training budget).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def load(spec: str) -> tuple[str, dict]:
    name, _, path = spec.partition("=")
    if not path:
        raise SystemExit(f"expected NAME=RESULT.json, got {spec!r}")
    return name, json.loads(Path(path).read_text())


def paired(x: list[float], y: list[float]) -> tuple[float, float]:
    """Mean and standard error of y - x over samples."""
    if len(x) != len(y) or len(x) < 2:
        raise SystemExit(f"paired comparison needs equally many (>= 2) samples, got {len(x)} and {len(y)}")
    d = [b - a for a, b in zip(x, y)]
    mu = sum(d) / len(d)
    sd = math.sqrt(sum((v - mu) ** 2 for v in d) / (len(d) - 1))
    return mu, sd / math.sqrt(len(d))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", nargs="+", help="NAME=path/to/result.json")
    ap.add_argument("--metric", default="masked_psnr")
    a = ap.parse_args(argv)
    runs = dict(load(s) for s in a.results)
    for name, d in runs.items():
        m = d["metrics"][a.metric]
        print(
            f"{name:10s} {a.metric} {m['mean']:.3f} (std {m['std']:.2f}, n {m['n']}) | seed {d['seed']} | "
            f"rev {d['git_revision'][:12]} | overrides {' '.join(d['overrides'])} | "
            f"train wall {d['wall_time_s']['train']:.0f} s"
        )
    names = list(runs)
    for i, p in enumerate(names):
        for q in names[i + 1 :]:
            mu, se = paired(runs[p]["per_sample"][a.metric], runs[q]["per_sample"][a.metric])
            print(f"{q} - {p}: {mu:+.3f} (paired over the test samples, SE {se:.3f})")


if __name__ == "__main__":
    main()
