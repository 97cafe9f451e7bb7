#!/usr/bin/env python
"""Adds ``preset_drift`` and ``config_key`` to result files written before the protocols recorded them.

The leaderboard labels and groups rows by these two fields only (``dlp3d.eval.protocols.labels``); a file
without them is labelled with its recorded overrides. Until they existed, the leaderboard computed the drift
itself by comparing each file's config with the presets of the checkout that regenerated it, so the labels
of the committed tables are those of the revision that last regenerated them. ``--presets-at REV`` computes
the drift with that revision's sources (extracted with ``git archive`` into a temporary folder and run
there), so the labels stay what the tables show; without it, this checkout's presets are used. The
``config_key`` is computed here, from the recorded config. Each changed file is rewritten atomically with a
new checksum (``dlp3d.eval.results.write_result``); files that already carry both fields, or have no config
to label, are left as they are.

``--relabel`` is for a preset that changed: it recomputes the drift of every file under the given folder
against this checkout's presets even where the file carries one, so the rows trained under the old preset
show what now differs (e.g. ``cpu + train.steps=3000`` once the preset trains 8000 steps) instead of
sitting beside the new rows under one label. Only the label moves; the config key must stay what the file
recorded (it is checked), and the metrics are untouched.

    python scripts/migrate_result_labels.py leaderboard/results --presets-at 9a3e18d [--dry-run]
    python scripts/migrate_result_labels.py leaderboard/results/recon/cpu-robot-3000 --relabel
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

FIELDS = ("preset_drift", "config_key")
PACKAGES = ("core", "baselines", "policy", "eval")


def _drift_here(recs: dict[str, dict]) -> dict[str, list[str] | None]:
    from dlp3d.eval.protocols.labels import record_label_fields

    return {p: record_label_fields(r).get("preset_drift") for p, r in recs.items()}


def _worker(results: str) -> None:
    """Runs inside the old revision's sources: prints ``{path: drift}`` as its leaderboard computed it."""
    try:
        from dlp3d.eval.protocols.labels import record_label_fields

        def drift(r):
            return record_label_fields(r).get("preset_drift")

    except ImportError:  # a revision from before the labels: its leaderboard compared with the presets
        from dlp3d.eval.leaderboard.build import config_drift as drift
    from dlp3d.eval.results import iter_results

    json.dump({str(p): drift(r) for p, r in iter_results(results)}, sys.stdout)


def _drift_at(rev: str, results: str) -> dict[str, list[str] | None]:
    here = Path(__file__).resolve().parent
    repo = subprocess.run(
        ["git", "-C", str(here), "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=True
    ).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        tar = Path(tmp, "src.tar")
        with tar.open("wb") as f:
            subprocess.run(["git", "-C", repo, "archive", rev, "packages"], stdout=f, check=True)
        with tarfile.open(tar) as t:
            t.extractall(tmp, filter="data")
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join(str(Path(tmp, "packages", p, "src")) for p in PACKAGES),
        }
        out = subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), "--worker", str(Path(results).resolve())],
            env=env,
            capture_output=True,
            text=True,
            cwd=tmp,
        )
        if out.returncode:
            raise SystemExit(f"computing the drift at {rev} failed:\n{out.stderr}")
        by_abs = json.loads(out.stdout)
    return {str(Path(p).relative_to(Path(results).resolve())): d for p, d in by_abs.items()}


def migrate(
    results: str, *, presets_at: str | None = None, dry_run: bool = False, relabel: bool = False
) -> list[str]:
    """Adds the fields to every result file under ``results`` that lacks one (with ``relabel``: recomputes
    them for every file); returns the paths changed."""
    from dlp3d.eval.protocols.labels import record_label_fields
    from dlp3d.eval.protocols.runner import import_plugins
    from dlp3d.eval.results import iter_results, read_result, write_result

    import_plugins(())  # the baselines' models and the robot datasets, as a protocol run has them
    todo = {str(p): r for p, r in iter_results(results) if relabel or not all(k in r for k in FIELDS)}
    if presets_at is None:
        drift = _drift_here(todo)
    else:
        rel = _drift_at(presets_at, results)
        drift = {p: rel[str(Path(p).relative_to(results))] for p in todo}
    changed = []
    for p, rec in todo.items():
        fields = record_label_fields(rec)
        if not fields:  # no config to label
            continue
        fields["preset_drift"] = drift[p]
        if relabel:
            if rec.get("config_key") not in (None, fields["config_key"]):
                raise SystemExit(
                    f"{p}: its config key {rec['config_key']} is not what its config hashes to now "
                    f"({fields['config_key']}); relabel only moves the drift, so it stops here"
                )
            if all(rec.get(k) == fields[k] for k in FIELDS):
                continue
        changed.append(p)
        if not dry_run:
            write_result(p, {**rec, **fields})
            assert {k: read_result(p)[k] for k in fields} == fields
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="a results directory (e.g. leaderboard/results)")
    ap.add_argument("--presets-at", metavar="REV", help="compute the drift with this git revision's presets")
    ap.add_argument("--dry-run", action="store_true", help="list the files it would rewrite")
    ap.add_argument(
        "--relabel",
        action="store_true",
        help="recompute the drift of every file (after a preset change), not only of files without one",
    )
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        _worker(a.results)
        return 0
    paths = migrate(a.results, presets_at=a.presets_at, dry_run=a.dry_run, relabel=a.relabel)
    print(f"{'would rewrite' if a.dry_run else 'rewrote'} {len(paths)} result file(s)", file=sys.stderr)
    for p in paths:
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
