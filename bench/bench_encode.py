"""Eval-mode encode latency of one 64³ RGB frame (what a policy rollout pays per step: K-means prior,
glimpses, attribute/appearance CNNs, background encoder, interaction transformer), against the issue-9
target (<= 50 ms here).

    python bench/bench_encode.py [--res 64] [--threads 1,2] [--reps 5] [--quick]

The model is the paper configuration (``bench_train_step.paper_config``: K 64, M 24, glimpse 0.25) in eval
mode (posterior means, fixed-seed prior), ``model.encode(x, occ)`` (``torch.no_grad``), fp32 and bf16
autocast; the prior alone is timed too (its share of the encode).
"""

from __future__ import annotations

import argparse

import common  # noqa: F401  (sys.path)
import torch
from bench_train_step import paper_config
from common import (
    TARGETS,
    add_timing_args,
    peak_rss_gb,
    print_machine,
    record,
    set_threads,
    timeit,
    timing_choice,
)
from voxel_model_costs import scene

from dlp3d.core.models.voxel.model import DLP3DVoxel


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--particles", type=int, default=24)
    add_timing_args(ap, "1 thread, 3 repetitions")
    a = ap.parse_args(argv)
    print_machine()
    threads, reps = timing_choice(a)
    n = a.res
    torch.manual_seed(0)
    model = DLP3DVoxel(paper_config(n, a.particles), (n, n, n)).eval()
    data = scene(1, n)
    x, occ = data["x"], data["occ"]
    recs = []
    for thr in threads:
        set_threads(thr)
        with torch.no_grad():
            tp = timeit(lambda: model.prior(x, occ), reps)
        for prec in ("fp32", "bf16"):
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=prec == "bf16"):
                t = timeit(lambda: model.encode(x, occ), reps)
            est = t.cpu / thr
            recs.append(
                record(
                    "encode", res=n, threads=thr, precision=prec, particles=a.particles, timing=t, prior=tp
                )
            )
            tgt = TARGETS["encode_64_ms"] / 1e3
            print(
                f"encode one {n}^3 frame {prec} {thr}t: {t.fmt('ms')}, min CPU {t.cpu_min * 1e3:.1f} ms | "
                f"prior alone CPU {tp.cpu * 1e3:.1f} ms "
                f"({tp.cpu / t.cpu:.0%}) | target <= {tgt * 1e3:.0f} ms: CPU/threads {est * 1e3:.0f} ms -> "
                f"{'met' if est <= tgt else 'NOT met'}",
                flush=True,
            )
    print(f"peak RSS {peak_rss_gb():.2f} GB")
    return recs


if __name__ == "__main__":
    main()
