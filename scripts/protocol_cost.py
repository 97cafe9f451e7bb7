#!/usr/bin/env python
"""How much training time a set of protocol results cost, per leaderboard table.

    .venv/bin/python scripts/protocol_cost.py RESULTS_DIR [--runs OUT ...] [--protocol P] [--preset cpu]

For every result file under RESULTS_DIR (e.g. leaderboard/results) of the given protocol and preset it takes
the training time of the checkpoint the result was evaluated on, summed over every call of an interrupted and
resumed run:
- the result's ``wall_time_s.train_cumulative`` when it has one (results written since it was recorded);
- else the checkpoint's logged history, found under the --runs output folders (``<out>/<checkpoint>``): each
  call of the trainer logs ``elapsed_s`` from its own start, so a call's time is its last logged value;
- else the result's ``wall_time_s.train`` (this invocation only: a lower bound), counted as such.
Prints runs, hours and minutes per run per table, and the total.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path


def history_seconds(history: list[dict]) -> float:
    """Sum over trainer calls of each call's last logged ``elapsed_s`` (it restarts at 0 when a run
    resumes)."""
    total, last = 0.0, 0.0
    for row in history:
        e = float(row.get("elapsed_s", 0.0))
        if e < last:
            total += last
        last = e
    return total + last


def train_seconds(rec: dict, runs: list[Path]) -> tuple[float, str]:
    """(seconds, source) for one result record; source is 'cumulative' | 'history' | 'lower bound'."""
    wall = rec.get("wall_time_s", {})
    if wall.get("train_cumulative") is not None:
        return float(wall["train_cumulative"]), "cumulative"
    for out in runs:
        state = out / rec.get("checkpoint", "") / "trainer_state.json"
        if rec.get("checkpoint") and state.is_file():
            return history_seconds(json.loads(state.read_text())["history"]), "history"
    return float(wall.get("train", 0.0)), "lower bound"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("results", type=Path, help="folder of result files (searched recursively)")
    ap.add_argument("--runs", type=Path, nargs="*", default=[], help="protocol output folders (--out)")
    ap.add_argument("--protocol", default="recon", help="protocol of the results to count (default recon)")
    ap.add_argument("--preset", default="cpu", help="preset of the results to count (default cpu)")
    args = ap.parse_args()

    from dlp3d.eval.results import iter_results

    seconds: dict[str, float] = defaultdict(float)
    count: dict[str, int] = defaultdict(int)
    sources: dict[str, int] = defaultdict(int)
    for _, rec in iter_results(args.results):  # verified result files only
        if rec.get("protocol") != args.protocol or rec.get("preset") != args.preset:
            continue
        s, src = train_seconds(rec, args.runs)
        seconds[rec["table"]] += s
        count[rec["table"]] += 1
        sources[src] += 1
    if not count:
        raise SystemExit(f"no {args.protocol} results at preset {args.preset} under {args.results}")
    for table in sorted(count):
        per = seconds[table] / count[table] / 60
        print(f"{table:26s} {count[table]:4d} runs {seconds[table] / 3600:7.2f} h {per:6.1f} min/run")
    print(f"{'all':26s} {sum(count.values()):4d} runs {sum(seconds.values()) / 3600:7.2f} h")
    print("training time from: " + ", ".join(f"{k} {v}" for k, v in sorted(sources.items())))


if __name__ == "__main__":
    main()
