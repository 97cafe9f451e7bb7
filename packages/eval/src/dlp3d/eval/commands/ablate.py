"""``dlp3d-eval ablate``: named ablation protocols (config overrides on the reconstruction protocol)."""

from __future__ import annotations

import argparse

from ._protocol_args import add_common, common_kwargs, execute, split_names

HELP = "named ablation protocols (prior, chroma, glimpse, particles, occupancy loss, RGB-D encoding)"


def _description() -> str:
    from ..protocols.ablate import ABLATIONS

    lines = [
        "Named ablations: each setting is a set of config overrides on the method's preset, run through",
        "the seeded reconstruction protocol (same result files, resume and launchers as `recon`).",
        "",
    ]
    for a in ABLATIONS.values():
        settings = ", ".join(f"{s} [{' '.join(ov)}]" for s, ov in a.settings)
        lines.append(f"  {a.name:<14} {a.method}: {a.summary}")
        lines.append(f"  {'':<14} settings: {settings}")
    lines += [
        "",
        "examples:",
        "  dlp3d-eval ablate --ablation prior chroma --preset smoke --seeds 1",
        "  dlp3d-eval ablate --ablation all --preset cpu --out runs/cpu   # same --out as recon: shared "
        "checkpoints",
    ]
    return "\n".join(lines)


DESCRIPTION = _description()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--ablation",
        nargs="+",
        default=["all"],
        metavar="NAME",
        help="ablation names (listed above) or 'all'",
    )
    parser.add_argument(
        "--dataset",
        nargs="+",
        metavar="NAME",
        help="dataset(s) to ablate on (default: each ablation's default)",
    )
    add_common(parser, "runs/ablate")


def run(args: argparse.Namespace) -> int:
    from ..protocols.ablate import plan_ablation

    plan = plan_ablation(
        split_names(args.ablation) or ["all"],
        split_names(args.dataset),
        args.seeds,
        args.preset,
        args.out,
        overrides=tuple(args.overrides),
        seed_offset=args.seed_offset,
        **common_kwargs(args),
    )
    return execute(plan, args)
