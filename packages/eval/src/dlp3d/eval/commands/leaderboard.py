"""``dlp3d-eval leaderboard``: regenerate leaderboard/*.md and *.csv from result files only."""

from __future__ import annotations

import argparse
import sys

HELP = "regenerate leaderboard/*.md, *.csv and *.png from result files"

DESCRIPTION = """Regenerate the leaderboard tables from result files only.

Reads every result file (schema "dlp3d.result", see docs/EVALUATION.md) under --results, groups them by paper
table, dataset, method, setting and preset, and writes one Markdown and one CSV file per paper table (plus
README.md, an index) into --out: our mean ± std over seeds next to the paper's published numbers, with the
preset, hardware, dates and git revisions of our runs; and one PNG per table (ours with error bars next to the
paper's, one panel per metric), embedded in README.md (--no-plots: tables only). The output depends only on
the result files, so running it twice on the same files gives byte-identical tables and plots (matplotlib's
default style on the Agg canvas, no date or software version in the PNGs).

examples:
  dlp3d-eval leaderboard --results runs/quickstart --out runs/quickstart/leaderboard
  dlp3d-eval leaderboard --results runs/cpu --out leaderboard"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--results", default="runs", help="directory searched recursively for result files (default: runs)"
    )
    parser.add_argument("--out", default="leaderboard", help="output directory (default: leaderboard)")
    parser.add_argument(
        "--skip-corrupt",
        action="store_true",
        help="skip (with a warning) result files that fail their checksum instead of stopping",
    )
    parser.add_argument("--no-plots", action="store_true", help="write the tables only, no PNG plots")


def run(args: argparse.Namespace) -> int:
    from dlp3d.core.io import CorruptFileError

    from ..leaderboard import build_leaderboard

    try:
        paths = build_leaderboard(
            args.results, args.out, strict=not args.skip_corrupt, plots=not args.no_plots
        )
    except (FileNotFoundError, CorruptFileError) as e:
        print(f"dlp3d-eval leaderboard: {e}", file=sys.stderr)
        return 1
    print(f"wrote {len(paths)} files to {args.out}")
    return 0
