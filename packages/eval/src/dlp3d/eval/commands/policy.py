"""``dlp3d-eval policy``: the imitation-learning protocol (see :mod:`dlp3d.eval.protocols.policy`)."""

from __future__ import annotations

import argparse
import sys

HELP = "imitation-learning protocol: representation + EC-Diffuser/EquiDiff, seeded rollouts"

DESCRIPTION = """Imitation-learning protocol (the paper's policy tables).

For every task of the suite and every method: demonstrations and fused frames (generated when missing), the
frozen representation (trained, or reused by config hash, or given with --representation), token trajectories,
the policy (EC-Diffuser on particle tokens, or EquiDiff on voxels), then seeds {42, 123, 456} x N live
closed-loop rollouts (both cameras -> fuse -> voxelise -> encode -> plan -> execute -> replan; 500 steps at
most; success from the environment; no scripted help). One result file per seed (success_rate_pct per
rollout); interrupted runs resume. Finally the leaderboard is regenerated next to the paper's numbers (PerAct:
published numbers only).

methods:
{methods}
presets:
{presets}
rlbench10 needs RLBench + PyRep + CoppeliaSim; without them it stops at once with the install steps.

examples:
  dlp3d-eval policy --suite mimicgen12 --tasks stack --methods 3d-dlp,2d-dlp --preset cpu
  dlp3d-eval policy --suite mimicgen12 --tasks stack --methods equidiff --preset smoke --record
  dlp3d-eval policy --suite mimicgen12 --tasks stack --representation 3d-dlp=runs/vc/checkpoints
  dlp3d-eval policy --suite mimicgen12 --tasks stack --methods oracle --preset cpu
      --set policy.train.steps=8000 --set policy.train.lr_schedule=cosine --set suite.n_rollouts=10

--set KEY=VALUE: policy.model.<field> / policy.train.<field> (EC-Diffuser or EquiDiff configs), suite.<field>
(the suite preset: n_demos, n_rollouts, demo_noise, ...), anything else the representation's run config; all
recorded in the result files, part of the policy's folder key and of the stale-result check."""


def _methods_help() -> str:
    from dlp3d.policy.methods import POLICY_METHODS

    return "\n".join(f"  {m.name:<10} {m.summary}" for m in POLICY_METHODS.values())


def _presets_help() -> str:
    """One line per suite preset, read from the presets themselves (so the help cannot drift from them)."""
    from dlp3d.eval.protocols.suite_presets import get_suite_preset

    notes = {
        "smoke": "seconds-minutes, tests",
        "cpu": "one task x one method in < 2 h on one thread",
        "paper": "the paper's policy table",
    }
    lines = []
    for name, note in notes.items():
        p = get_suite_preset(name)
        noise = f", DART noise {p.demo_noise:g}" if p.demo_noise else ""
        lines.append(
            f"  {name:<6} {p.n_demos} demos{noise}, {p.resolution}^3, {p.n_rollouts} rollouts/seed x "
            f"{len(p.seeds)} seeds, {p.max_steps} steps max ({note})"
        )
    return "\n".join(lines)


DESCRIPTION = DESCRIPTION.replace("{methods}", _methods_help()).replace("{presets}", _presets_help())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", required=True, choices=["mimicgen12", "rlbench10"], help="task suite")
    parser.add_argument("--tasks", action="append", help="task names, comma separated (default: the suite's)")
    parser.add_argument("--methods", action="append", help="methods, comma separated (see the list above)")
    parser.add_argument(
        "--preset", default="smoke", choices=["smoke", "cpu", "paper"], help="(default smoke)"
    )
    parser.add_argument("--out", default="runs/policy", help="output root (default runs/policy)")
    parser.add_argument(
        "--data-root",
        help="data root; the preset's demos and frames go to <root>/policy-<preset>/ (default: <out>/data "
        "for --preset smoke, so a smoke run writes nothing outside --out; else $DLP3D_DATA or ./data)",
    )
    parser.add_argument(
        "--record",
        nargs="?",
        const="all",
        default=False,
        choices=("all", "outcomes"),
        help="rerun recording of executed frames + imagined plans: a new run records its first episode; on a "
        "finished (task, method) --record reruns and records every episode, --record outcomes only the "
        "first successful and the first failed one (with their PNG strips)",
    )
    parser.add_argument(
        "--representation",
        action="append",
        default=[],
        metavar="METHOD=PATH",
        help="use this trained representation checkpoint (run folder, step_* folder or "
        "pretrained:<method>/<dataset>) for METHOD instead of training one",
    )
    parser.add_argument("--demos", help="demonstrations HDF5 to use (e.g. an official MimicGen file)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override (repeatable): policy.train.steps=8000, policy.model.n_layers=4, "
        "suite.n_rollouts=10, or the representation's run config, e.g. train.steps=50",
    )
    parser.add_argument("--leaderboard", help="leaderboard output directory (default: <out>/leaderboard)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _names(values):
    return [n for v in values for n in v.split(",") if n] if values else None


def run(args: argparse.Namespace) -> int:
    from dlp3d.core.config import ConfigError

    from ..protocols.policy import run_policy_protocol

    reps = {}
    for item in args.representation:
        k, sep, v = item.partition("=")
        if not sep:
            print(f"dlp3d-eval policy: --representation {item!r}: expected METHOD=PATH", file=sys.stderr)
            return 2
        reps[k] = v
    try:
        return run_policy_protocol(
            args.suite,
            _names(args.tasks),
            _names(args.methods),
            args.preset,
            out=args.out,
            data_root=args.data_root,
            record=args.record,
            representation=reps,
            overrides=args.overrides,
            demos=args.demos,
            leaderboard=args.leaderboard,
            progress=not args.no_progress,
        )
    except ConfigError as e:
        print(f"dlp3d-eval policy: {e}", file=sys.stderr)
        return 2
