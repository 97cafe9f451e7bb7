"""``dlp3d-eval``: the suite's command line. A thin layer over the importable library.

Each subcommand lives in ``dlp3d.eval.commands.<name>`` and exposes

    HELP: str                                   # one line for the top-level listing
    def add_arguments(parser) -> None           # its flags
    def run(args) -> int                        # its work; returns the exit status

so commands can be added without touching this file beyond the ``COMMANDS`` list.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = [
    ("data", "generate or convert datasets (generic-shapes, demos, frames, external datasets)"),
    ("train", "train one model (3D-DLP-VC/-V/-D, 2D-DLP, AE, VAE, SAVi, SLATE) on one dataset"),
    ("recon", "seeded reconstruction protocol: train/reuse, evaluate, write result files"),
    (
        "ablate",
        "named ablation protocols (prior, chroma, glimpse, particles, occupancy loss, RGB-D encoding)",
    ),
    ("policy", "imitation-learning protocol: representation + EC-Diffuser/EquiDiff, seeded rollouts"),
    ("probe", "token probe: how well a frozen representation's tokens locate the task's objects"),
    ("presets", "what each named preset (smoke, cpu, paper) sets for every model and policy"),
    ("leaderboard", "regenerate leaderboard/*.md and *.csv from result files"),
    ("view", "write a rerun recording (.rrd) and PNG figures of a decomposition"),
    ("edit", "latent editing: move/scale/remove a particle and write the before/after scene"),
    (
        "pretrained",
        "pretrained checkpoints in the repository: list, evaluate on fresh scenes, pack from a run",
    ),
]

EPILOG = """examples:
  dlp3d-eval data generic-shapes --n 200 --resolution 32
  dlp3d-eval train --model 3d-dlp-vc --dataset generic-shapes-rgb --preset cpu
  dlp3d-eval recon --dataset all --preset smoke --seeds 3
  dlp3d-eval policy --suite mimicgen12 --tasks stack --preset cpu
  dlp3d-eval leaderboard
  dlp3d-eval pretrained eval --all --scenes 16

Run `dlp3d-eval <command> --help` for each command's flags."""


def _load(name: str):
    """The command module ``dlp3d.eval.commands.<name>`` (every name in :data:`COMMANDS` has one)."""
    return importlib.import_module(f"dlp3d.eval.commands.{name}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dlp3d-eval",
        description="3D Deep Latent Particles: datasets, training, reconstruction and policy protocols, "
        "leaderboard tables and rerun recordings.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="<command>")
    for name, help_text in COMMANDS:
        mod = _load(name)
        p = sub.add_parser(
            name,
            help=getattr(mod, "HELP", help_text),
            description=getattr(mod, "DESCRIPTION", None) or getattr(mod, "HELP", help_text),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    from dlp3d.core.train.checkpoint import git_revision

    git_revision()  # pinned now (cached): results and checkpoints name the code this command started with
    return int(args._run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
