#!/usr/bin/env python
"""Adds ``preset_drift`` and ``config_key`` to result files written before the protocols recorded them.

The leaderboard labels and groups rows by these two fields only (``dlp3d.eval.protocols.labels``); a file
without them is labelled with its recorded overrides. This computes them once, from each file's recorded
config and this checkout's presets — exactly what the leaderboard showed for it while it still compared with
today's presets — and rewrites the file atomically with a new checksum (``dlp3d.eval.results.write_result``).
Files that already carry both fields, or have no config to label, are left as they are.

    python scripts/migrate_result_labels.py leaderboard/results [--dry-run]
"""

from __future__ import annotations

import argparse
import sys

from dlp3d.eval.protocols.labels import record_label_fields
from dlp3d.eval.protocols.runner import import_plugins
from dlp3d.eval.results import iter_results, read_result, write_result

FIELDS = ("preset_drift", "config_key")


def migrate(root: str, *, dry_run: bool = False) -> list[str]:
    """Adds the fields to every result file under ``root`` that lacks one; returns the paths changed."""
    import_plugins(())  # the baselines' models and the robot datasets, as a protocol run has them
    changed = []
    for path, rec in iter_results(root):
        if all(k in rec for k in FIELDS):
            continue
        fields = record_label_fields(rec)
        if not fields:
            continue
        changed.append(str(path))
        if not dry_run:
            write_result(path, {**rec, **fields})
            assert {k: read_result(path)[k] for k in fields} == fields
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="a results directory (e.g. leaderboard/results)")
    ap.add_argument("--dry-run", action="store_true", help="list the files it would rewrite")
    a = ap.parse_args(argv)
    paths = migrate(a.results, dry_run=a.dry_run)
    print(f"{'would rewrite' if a.dry_run else 'rewrote'} {len(paths)} result file(s)", file=sys.stderr)
    for p in paths:
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
