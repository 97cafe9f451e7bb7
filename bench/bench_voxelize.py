"""Voxelisation throughput: 200k points into 32^3 / 64^3 / 128^3 RGB(O) grids, against the 100 ms target.

    .venv/bin/python bench/bench_voxelize.py [--points 200000] [--repeats 7] [--labels]

Prints, per resolution, the best and median wall time of ``dlp3d.core.geometry.voxelize`` (mode "rgbo",
uint8 colours; with ``--labels`` also the per-voxel majority vote), the best CPU time of this process (closer
to the unloaded figure on a shared, oversubscribed machine), the throughput in points/s (from the median wall
time) and the ratio of the median wall time to the 100 ms target (< 1 is faster than the target).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dlp3d.core.geometry import voxelize

TARGET_S = 0.100


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=200_000, help="points per cloud (default 200000)")
    ap.add_argument("--repeats", type=int, default=7, help="timed repetitions per resolution (default 7)")
    ap.add_argument(
        "--labels", action="store_true", help="also carry per-point instance labels (majority vote)"
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    n = args.points
    # a tabletop-like cloud: 80% near the table plane, the rest spread through the box, 1% outside the box
    pts = rng.uniform([-0.41, -0.31, -0.01], [0.41, 0.31, 0.19], size=(n, 3))
    pts[: int(0.8 * n), 2] = rng.normal(0.0, 0.01, size=int(0.8 * n))
    pts[: n // 100] *= 5.0
    cols = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    labels = rng.integers(0, 8, size=n) if args.labels else None
    print(f"voxelize: {n} points, mode rgbo{' + labels' if args.labels else ''}, {args.repeats} repeats")
    print(
        f"{'grid':>6} {'best ms':>9} {'median ms':>10} {'cpu ms':>8} {'Mpoints/s':>10} {'median/100ms':>13}"
    )
    for res in (32, 64, 128):
        kw = dict(pmin=[-0.41, -0.31, -0.01], pmax=[0.41, 0.31, 0.19], resolution=res, mode="rgbo")
        voxelize(pts, cols, labels, **kw)  # warm-up
        times, cpu = [], []
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            g = voxelize(pts, cols, labels, **kw)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
        best, med = min(times), float(np.median(times))
        print(
            f"{res:>5}^3 {best * 1e3:9.1f} {med * 1e3:10.1f} {min(cpu) * 1e3:8.1f} {n / med / 1e6:10.2f}"
            f" {med / TARGET_S:13.2f}   (occupied {g.n_occupied}, dropped {g.n_outside + g.n_nonfinite})"
        )


if __name__ == "__main__":
    main()
