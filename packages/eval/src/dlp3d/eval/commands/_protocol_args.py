"""Flags shared by the protocol commands (recon, ablate)."""

from __future__ import annotations

import argparse
import json
import sys


def _kv(items: list[str], flag: str) -> dict:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep:
            raise SystemExit(f"{flag} {it!r}: expected KEY=VALUE")
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def split_names(values: list[str] | None) -> list[str] | None:
    if not values:
        return None
    return [n for v in values for n in v.split(",") if n]


def add_common(parser: argparse.ArgumentParser, out_default: str) -> None:
    parser.add_argument(
        "--seeds", type=int, default=3, help="number of seeds per (dataset, method) (default 3)"
    )
    parser.add_argument("--seed-offset", type=int, default=0, help="first seed (default 0)")
    parser.add_argument("--preset", default="smoke", help="smoke | cpu | paper (default: smoke)")
    parser.add_argument(
        "--out",
        default=out_default,
        help=f"output root (default: {out_default}): results/, checkpoints/, recordings/, leaderboard/",
    )
    parser.add_argument(
        "--data-root", help="data root (default: <out>/data for --preset smoke, else $DLP3D_DATA or ./data)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override applied to every job, e.g. train.steps=50 (repeatable; it "
        "changes the config hash, hence the checkpoint)",
    )
    parser.add_argument(
        "--launcher",
        choices=["local", "submitit"],
        default="local",
        help="local: jobs run one after another in this process; submitit: one submitit job "
        "each (SLURM when available; --cluster local for a local test)",
    )
    parser.add_argument(
        "--cluster", help="submitit AutoExecutor cluster: slurm | local | debug (default: auto)"
    )
    parser.add_argument(
        "--slurm",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="submitit executor parameter, e.g. timeout_min=120, slurm_partition=gpu, "
        "gpus_per_node=1 (repeatable)",
    )
    parser.add_argument("--leaderboard", help="regenerate the leaderboard here (default: <out>/leaderboard)")
    parser.add_argument(
        "--no-generate",
        action="store_true",
        help="do not generate missing local datasets (skip them instead)",
    )
    parser.add_argument(
        "--generate-all",
        action="store_true",
        help="also generate slow local datasets (robot demos in simulation) that --preset smoke skips",
    )
    parser.add_argument(
        "--generate-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="option passed to DatasetSpec.generate for missing datasets (repeatable)",
    )
    parser.add_argument("--no-record", action="store_true", help="no rerun recordings / PNG figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="MODULE",
        help="import MODULE first (it may register your own models/datasets; repeatable)",
    )
    parser.add_argument("--dry-run", action="store_true", help="print the jobs and skips, run nothing")


def common_kwargs(args: argparse.Namespace) -> dict:
    return dict(
        data_root=args.data_root,
        generate=not (args.no_generate or args.dry_run),
        generate_options=_kv(args.generate_option, "--generate-option"),
        record=not args.no_record,
        progress=not args.no_progress,
        generate_all=args.generate_all,
        plugins=tuple(args.plugin),
    )


def nothing_to_run(plan, command: str) -> str | None:
    """The error of a plan in which nothing asked for can run (no job, only skips), listing the known
    dataset and model names; None when some job can run."""
    if plan.jobs:
        return None
    from dlp3d.core.data.registry import list_datasets, list_registered
    from dlp3d.core.models.registry import list_models

    what = sorted({s.what for s in plan.skipped}) or ["dataset"]
    lines = [f"dlp3d-eval {command}: nothing to run: every {' and '.join(what)} asked for was skipped:"]
    lines += [f"  {s.what} {s.name}: {s.reason}" for s in plan.skipped]
    builtin = list_registered()
    imported = [n for n in list_datasets(imported=True) if n not in builtin]
    lines.append(f"known datasets: {', '.join(builtin)}")
    if imported:
        lines.append(f"imported datasets (data root): {', '.join(imported)}")
    if "method" in what:
        lines.append(f"known methods: {', '.join(list_models())}")
    return "\n".join(lines)


def execute(plan, args: argparse.Namespace, command: str = "recon") -> int:
    """Runs (or with --dry-run lists) a protocol plan. Exit status: 2 when nothing asked for can run (every
    dataset or method was skipped: an unknown name, missing external files, ...), else the protocol's."""
    from ..protocols.recon import run_protocol
    from ..protocols.runner import import_plugins, result_state

    empty = nothing_to_run(plan, command)
    if empty is not None:
        print(empty, file=sys.stderr)
        return 2
    if args.dry_run:
        for s in plan.skipped:
            print(f"skip {s.what} {s.name}: {s.reason}")
        for j in plan.jobs:
            import_plugins(j.plugins)
            state, detail = result_state(j)
            print(f"job  {j.protocol} {j.label} [{j.preset}] {state}" + (f" ({detail})" if detail else ""))
        return 0
    return run_protocol(
        plan,
        launcher=args.launcher,
        cluster=args.cluster,
        slurm=_kv(args.slurm, "--slurm"),
        leaderboard=args.leaderboard,
        out=args.out,
    )
