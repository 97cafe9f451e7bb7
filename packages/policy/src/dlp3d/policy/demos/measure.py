"""Measures each scripted demonstrator's success rate over seeded episodes (no cameras, nothing recorded).

    nice -n 10 python -m dlp3d.policy.demos.measure --tasks stack square --n 50 --seed 1000 --out rates.json

Episode ``i`` of task ``T`` starts from episode seed ``seed + i``; prints one JSON line per task and writes
all of them to ``--out`` (updated after every episode, so a long run can be split over seed ranges and
interrupted without losing the episodes already run).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys

from dlp3d.core.io import atomic_write_json

from .collect import measure_success
from .scripted import SCRIPTED_TASKS


def provenance(argv: list[str]) -> dict:
    """Where a measurement came from: the command, the UTC start time and the git revision of this checkout
    (``dirty``: the code a measurement runs — the demonstrators, the episode loop, the task environments — had
    uncommitted changes; None when git is unavailable)."""
    here = os.path.dirname(os.path.abspath(__file__))

    def git(*args):
        try:
            return subprocess.run(
                ["git", *args], cwd=here, capture_output=True, text=True, timeout=10, check=True
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None

    rev = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--", "scripted.py", "collect.py", "measure.py", "../envs")
    return {
        "command": "python -m dlp3d.policy.demos.measure " + " ".join(argv),
        "started_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "git_rev": rev,
        "dirty": None if status is None else bool(status),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(SCRIPTED_TASKS), choices=list(SCRIPTED_TASKS))
    p.add_argument("--n", type=int, default=50, help="episodes per task (default 50)")
    p.add_argument("--seed", type=int, default=1000, help="first episode seed (default 1000)")
    p.add_argument("--out", default=None, help="JSON file for the results")
    argv = sys.argv[1:] if argv is None else list(argv)
    a = p.parse_args(argv)
    prov = provenance(argv)
    results = {}
    if a.out and os.path.exists(a.out):
        with open(a.out) as f:
            results = json.load(f)

    def save(task, r):
        results[task] = {**r, "provenance": prov}
        if a.out:
            atomic_write_json(a.out, results)

    for task in a.tasks:
        r = measure_success(task, a.n, seed=a.seed, on_episode=lambda r, _t=task: save(_t, r))
        save(task, r)
        print(json.dumps(r), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
