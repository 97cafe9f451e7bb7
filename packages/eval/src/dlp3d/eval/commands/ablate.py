"""``dlp3d-eval ablate``: named ablation protocols (config overrides on the reconstruction protocol)."""

from __future__ import annotations

import argparse

from ._protocol_args import execute, split_names
from .recon import add_protocol_arguments, protocol_args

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
        "  dlp3d-eval ablate --ablation particles --setting M=8 M=16 --preset cpu --out runs/cpu",
        "  dlp3d-eval ablate --ablation all --preset cpu --out runs/cpu   # same --out as recon: shared "
        "checkpoints",
    ]
    return "\n".join(lines)


DESCRIPTION = _description()


#: the command's name lists (flag, default, help); the other flags are the protocols' shared ones
_NAME_FLAGS = (
    ("--ablation", ["all"], "ablation names (listed above) or 'all'"),
    ("--dataset", None, "dataset(s) to ablate on (default: each ablation's default)"),
    ("--setting", None, "only these settings (names listed above, e.g. M=8 M=16; default: all)"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_protocol_arguments(parser, "runs/ablate", *_NAME_FLAGS)


def run(args: argparse.Namespace) -> int:
    from ..protocols.ablate import plan_ablation

    plan = plan_ablation(
        split_names(args.ablation) or ["all"],
        split_names(args.dataset),
        *protocol_args(args),
        settings=split_names(args.setting),
    )
    return execute(plan, args, "ablate")
