"""Runs every benchmark in ``bench/`` one after the other (one process each, so peak-memory figures are
clean) and saves their output.

    python bench/run_all.py --quick      # everything small: a few minutes of CPU
    python bench/run_all.py              # the full figures of bench/README.md (tens of CPU-minutes)

Output: ``bench/results/run_all[_quick].txt`` (everything printed) and ``.jsonl`` (one JSON record per
measurement, from ``common.record``); the scaling plot goes to ``bench/results/scaling[_quick].png``. Run it
under ``nice`` on a shared machine; the figures to compare are the CPU times (see ``common.py``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import common  # noqa: F401  (sys.path)
from common import BENCH_DIR, print_machine

FULL = [
    ["bench_conv.py"],
    ["bench_train_step.py"],
    ["bench_prior.py"],
    ["bench_encode.py"],
    ["bench_plan.py"],
    ["bench_voxelize.py", "--repeats", "5"],
    ["bench_scaling.py"],
]
QUICK = [
    ["bench_conv.py", "--quick", "--threads", "1"],
    ["bench_train_step.py", "--quick", "--reps", "1"],
    ["bench_prior.py", "--quick"],
    ["bench_encode.py", "--quick"],
    ["bench_plan.py", "--quick"],
    ["bench_voxelize.py", "--points", "50000", "--repeats", "2"],
    ["bench_scaling.py", "--quick", "--out", str(BENCH_DIR / "results" / "scaling_quick.png")],
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small settings of every benchmark")
    ap.add_argument("--only", help="comma-separated script names to run (e.g. bench_prior.py,bench_plan.py)")
    a = ap.parse_args(argv)
    jobs = QUICK if a.quick else FULL
    if a.only:
        keep = set(a.only.split(","))
        jobs = [j for j in jobs if j[0] in keep]
    out_dir = BENCH_DIR / "results"
    out_dir.mkdir(exist_ok=True)
    stem = "run_all_quick" if a.quick else "run_all"
    log_path, json_path = out_dir / f"{stem}.txt", out_dir / f"{stem}.jsonl"
    json_path.unlink(missing_ok=True)
    env = {**os.environ, "DLP3D_BENCH_JSON": str(json_path)}
    failed = []
    with open(log_path, "w") as log:

        def emit(text: str) -> None:
            print(text, end="", flush=True)
            log.write(text)
            log.flush()

        print_machine()
        for job in jobs:
            emit(f"\n=== {' '.join(job)}\n")
            t0, c0 = time.perf_counter(), os.times()
            proc = subprocess.Popen(
                [sys.executable, str(BENCH_DIR / job[0]), *job[1:]],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                env=env,
            )
            assert proc.stdout is not None
            for line in proc.stdout:
                emit(line)
            rc = proc.wait()
            c1 = os.times()
            cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
            emit(f"--- {job[0]}: exit {rc}, wall {time.perf_counter() - t0:.0f} s, CPU {cpu:.0f} s\n")
            if rc:
                failed.append(job[0])
    print(f"\nlog: {log_path}\nrecords: {json_path}")
    if failed:
        print(f"FAILED: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
