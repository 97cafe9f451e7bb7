#!/usr/bin/env python
"""Scores a checkpoint on the test split of a result file's dataset and compares the per-sample metrics with
that result file: a check that regenerated data (or a moved checkpoint) are what the result was made from.

The checkpoint is scored exactly as the recon protocol scores (``dlp3d.eval.protocols.runner.score_dataset``:
eval mode, the result's seed and batch size, the run config's load options). Prints, per metric, whether
every sample is equal and the largest difference; exits 1 when a metric differs by more than ``--atol``.

    python scripts/rescore_checkpoint.py --checkpoint pretrained:3d-dlp-vc/mimicgen \\
        --result leaderboard/results/recon/cpu-3000-steps/mimicgen/3d-dlp-vc/seed0.json --data-root data
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, help="checkpoint folder, run folder or pretrained:<name>")
    ap.add_argument("--result", required=True, help="a recon result file that scored this checkpoint")
    ap.add_argument("--data-root", default=None, help="data root (default: $DLP3D_DATA or ./data)")
    ap.add_argument("--atol", type=float, default=1e-6, help="largest accepted per-sample difference")
    a = ap.parse_args(argv)

    import torch

    from dlp3d.core.data.registry import data_root, get_dataset_spec, load_dataset
    from dlp3d.core.train import load_trained
    from dlp3d.eval.protocols.runner import import_plugins, score_dataset
    from dlp3d.eval.results import read_result

    torch.set_num_threads(1)
    import_plugins(())
    ref = read_result(a.result)
    model, cfg = load_trained(a.checkpoint)
    test = load_dataset(ref["dataset"], "test", root=data_root(a.data_root), **cfg.data.load_options())
    per, _ = score_dataset(
        model,
        test,
        get_dataset_spec(ref["dataset"]).kind,
        "cpu",
        batch_size=int(ref["config"]["train"]["batch_size"]),
        seed=int(ref["seed"]),
        progress=False,
    )
    bad = 0
    for k, was in sorted(ref["per_sample"].items()):
        now = per.get(k)
        if now is None or len(now) != len(was):
            print(f"{k}: {len(was)} samples in the result, {0 if now is None else len(now)} now")
            bad += 1
            continue
        diff = max((abs(x - y) for x, y in zip(now, was) if x == x and y == y), default=0.0)
        same = all(x == y or (x != x and y != y) for x, y in zip(now, was))
        print(f"{k}: {len(now)} samples, identical {same}, largest difference {diff:.3g}")
        bad += diff > a.atol
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
