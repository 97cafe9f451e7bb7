"""K-means prior alone (appearance-aware, the paper's settings: K 64, 5 Lloyd iterations, N_keep 4000,
n_samp 2048) on a batch of RGB voxel scenes, against the issue-9 target (64³ batch 4 <= 0.1 s) and the
authors' implementation (about 1.2-2 s per batch at 64³).

    python bench/bench_prior.py [--res 32,64,128] [--batch 4] [--threads 1,2] [--reps 5] [--quick]

Runs ``dlp3d.core.models.voxel.priors.kmeans_prior_rgb`` with and without the occupancy channel (with it,
the candidates are the occupied voxels, as in training). Reports wall and process-CPU time per call.
"""

from __future__ import annotations

import argparse

import common  # noqa: F401  (sys.path)
import torch
from common import (
    AUTHORS,
    TARGETS,
    add_timing_args,
    print_machine,
    record,
    set_threads,
    timeit,
    timing_choice,
)
from voxel_model_costs import scene

from dlp3d.core.models.voxel.priors import kmeans_prior_rgb


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", default="32,64,128")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--K", type=int, default=64)
    add_timing_args(ap, "64^3 only, 1 thread, 3 repetitions")
    ap.add_argument("--profile", action="store_true", help="top operators of one 64^3 call (1 thread)")
    a = ap.parse_args(argv)
    print_machine()
    if a.profile:
        from torch.profiler import ProfilerActivity, profile

        set_threads(1)
        data = scene(a.batch, 64)
        kmeans_prior_rgb(data["x"], data["occ"], a.K)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            kmeans_prior_rgb(data["x"], data["occ"], a.K)
        print(
            prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=12, max_name_column_width=30)
        )
        return []
    ress = [64] if a.quick else [int(s) for s in a.res.split(",")]
    threads, reps = timing_choice(a)
    recs = []
    for res in ress:
        data = scene(a.batch, res)
        for thr in threads:
            set_threads(thr)
            for use_occ in (True, False):
                occ = data["occ"] if use_occ else None
                g = torch.Generator().manual_seed(0)
                t = timeit(lambda d=data, o=occ, g=g: kmeans_prior_rgb(d["x"], o, a.K, generator=g), reps)
                recs.append(
                    record(
                        "kmeans_prior", res=res, batch=a.batch, K=a.K, threads=thr, with_occ=use_occ, timing=t
                    )
                )
                line = (
                    f"kmeans prior {res}^3 batch {a.batch} K {a.K} {'with occ' if use_occ else 'no occ  '} "
                    f"{thr}t: {t.fmt('ms')}, min CPU {t.cpu_min * 1e3:.1f} ms"
                )
                if res == 64 and a.batch == 4:
                    lo, hi = AUTHORS["kmeans_64_b4_s"]
                    tgt = TARGETS["kmeans_64_b4_s"]
                    line += (
                        f" | target <= {tgt * 1e3:.0f} ms: {'met' if t.cpu / thr <= tgt else 'NOT met'} "
                        f"(CPU/threads {t.cpu / thr * 1e3:.0f} ms) | authors {lo:g}-{hi:g} s: "
                        f"{lo / t.cpu:.0f}-{hi / t.cpu:.0f}x less CPU"
                    )
                print(line, flush=True)
    return recs


if __name__ == "__main__":
    main()
