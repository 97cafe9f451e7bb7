#!/usr/bin/env python
"""Scores a probe's checkpoint on evenly spaced test frames: the protocol's metrics and per-label diagnostics.

For judging short probes (a few hundred to a thousand steps) without the full ``dlp3d-eval recon`` protocol:
loads ``<run>``'s newest checkpoint (or the given ``step_*`` folder), takes ``--frames`` test samples evenly
spaced over the test split of the dataset the run was trained on (with its load options, e.g. the ``crop``),
and prints one JSON line with the mean of every metric of :func:`dlp3d.eval.metrics.compute_metrics`
(``fg_ari``, ``fg_ari_objects``, ``object_recall``, ``masked_psnr``, ``iou``) and of the model's
``diagnostics`` in eval mode (posterior means). Leaderboard rows come from ``dlp3d-eval recon``, not this.

    python scripts/probe_eval.py runs/probes/p6 [--frames 48] [--batch 8]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def probe_eval(run: str | Path, frames: int = 48, batch: int = 8) -> dict[str, float]:
    import numpy as np
    import torch
    from torch.utils.data import DataLoader, Subset

    from dlp3d.core.data.registry import get_dataset_spec, load_dataset
    from dlp3d.core.train.trainer import load_trained
    from dlp3d.eval.metrics import compute_metrics

    model, cfg = load_trained(run)
    model.eval()
    ds = load_dataset(cfg.data.dataset, "test", root=cfg.data.root, **cfg.data.load_options())
    idx = sorted(set(np.linspace(0, len(ds) - 1, min(frames, len(ds))).astype(int).tolist()))
    kind = get_dataset_spec(cfg.data.dataset).kind
    robot = getattr(ds, "robot_label", None)
    groups = getattr(ds, "label_groups", None)
    per: dict[str, list[float]] = {}
    with torch.no_grad():
        for b in DataLoader(Subset(ds, idx), batch_size=batch):
            out = model.reconstruct(b)
            for k, v in compute_metrics(b, out, kind, robot).items():
                per.setdefault(k, []).extend(v.tolist())
            if callable(getattr(model, "diagnostics", None)):
                for k, v in model.diagnostics(b, model(b), groups).items():
                    per.setdefault(k, []).extend([v] * len(b["x"]))
    res = {k: round(float(np.nanmean(v)), 4) for k, v in per.items()}
    res["frames"] = len(idx)
    res["step"] = int(model.train_steps) if hasattr(model, "train_steps") else None
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="a `dlp3d-eval train` run folder or one of its checkpoints/step_* folders")
    p.add_argument("--frames", type=int, default=48, help="test frames, evenly spaced (default 48)")
    p.add_argument("--batch", type=int, default=8, help="evaluation batch size (default 8)")
    a = p.parse_args(argv)
    print(json.dumps({"run": str(a.run), **probe_eval(a.run, a.frames, a.batch)}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
