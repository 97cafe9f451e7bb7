"""``dlp3d-eval recon``: the seeded reconstruction protocol (train/reuse, evaluate, result files)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ._protocol_args import add_common, common_kwargs, execute, split_names

if TYPE_CHECKING:
    from ..protocols.recon import ProtocolOptions

HELP = "seeded reconstruction protocol: train/reuse, evaluate, write result files"

DESCRIPTION = """Seeded reconstruction protocol.

For each (dataset, method, seed): train (or reuse the checkpoint with the same config hash, or resume an
interrupted training), evaluate in eval mode on the test split, and write one JSON result file with per-sample
metrics, config, seed, git revision, hardware and wall time (docs/EVALUATION.md). Prints mean ± std over
seeds, regenerates the leaderboard and writes a rerun recording + PNG figures per (dataset, method).

--dataset all = every registered dataset present or generatable locally (missing local ones are generated);
datasets that need external files are listed as skipped with the instructions to get them.
Default methods: RGB voxels: 3d-dlp-vc ae vae; occupancy voxels: 3d-dlp-v ae vae; RGB-D: 3d-dlp-d ae vae savi
slate (2d-dlp on request: --methods). Models missing from this checkout are reported and skipped. When
nothing asked for can run (an unknown dataset or method name, external files missing), it exits with status 2
and lists the known dataset (and method) names. Datasets imported with `dlp3d-eval data ply | rgbd` are
known by name (from $DLP3D_DATA / ./data, and from --data-root).

Interrupt it at any time and run the same command again: finished result files are kept, the interrupted
training resumes from its last checkpoint.

examples:
  dlp3d-eval recon --dataset all --preset smoke --out runs/quickstart
  dlp3d-eval recon --dataset generic-shapes-rgb --methods 3d-dlp-vc,ae --seeds 3 --preset cpu --out runs/cpu
  dlp3d-eval recon --dataset all --preset paper --launcher submitit --slurm gpus_per_node=1"""


def add_protocol_arguments(
    parser: argparse.ArgumentParser, out_default: str, *names: tuple[str, list[str] | None, str]
) -> None:
    """The arguments of a protocol command (recon, ablate): its name lists, each ``(flag, default, help)``
    taking names space- or comma-separated (:func:`split_names`), then the flags every protocol shares
    (:func:`add_common`)."""
    for flag, default, text in names:
        parser.add_argument(flag, nargs="+", default=default, metavar="NAME", help=text)
    add_common(parser, out_default)


def protocol_args(args: argparse.Namespace) -> tuple[int, str, str, ProtocolOptions]:
    """``seeds, preset, out, options`` of a protocol's planning call, from the shared flags."""
    from ..protocols.recon import ProtocolOptions

    options = ProtocolOptions(
        overrides=tuple(args.overrides), seed_offset=args.seed_offset, **common_kwargs(args)
    )
    return args.seeds, args.preset, args.out, options


#: the command's name lists (flag, default, help); the other flags are the protocols' shared ones
_NAME_FLAGS = (
    ("--dataset", ["all"], "'all' or dataset names (space- or comma-separated)"),
    ("--methods", None, "model names (default: per dataset kind, see above)"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_protocol_arguments(parser, "runs/recon", *_NAME_FLAGS)


def run(args: argparse.Namespace) -> int:
    from dlp3d.core.data.registry import register_imported

    from ..protocols.recon import plan_recon

    if args.data_root:  # datasets imported under another data root are known by name too
        register_imported(args.data_root)
    plan = plan_recon(split_names(args.dataset) or ["all"], split_names(args.methods), *protocol_args(args))
    return execute(plan, args)
