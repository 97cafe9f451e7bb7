"""``dlp3d-eval data <what>``: dataset generation and conversion.

Each family of data subcommands lives in its own module listed in ``DATA_MODULES``; a module exposes
``register(subparsers)`` that adds one or more ``<what>`` parsers with ``set_defaults(_data_run=fn)``.
"""

from __future__ import annotations

import argparse
import importlib

HELP = "generate or convert datasets (generic-shapes, demos, frames, external datasets, your own: ply, rgbd)"

DATA_MODULES = [
    "dlp3d.eval.commands.data_synthetic",  # generic-shapes, generic-shapes-rgbd, 2d-generic-shapes
    "dlp3d.eval.commands.data_robot",  # demos, frames (robosuite / MimicGen HDF5)
    "dlp3d.eval.commands.data_external",  # rgbd-scenes-v2, shapenet-scenes, robosuite-objects, rlbench
    "dlp3d.eval.commands.data_imported",  # ply, rgbd: your own scenes
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="what", metavar="<what>")
    for modname in DATA_MODULES:
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as e:
            if e.name == modname:
                continue
            raise
        mod.register(sub)
    parser.set_defaults(_data_parser=parser)


def run(args: argparse.Namespace) -> int:
    fn = getattr(args, "_data_run", None)
    if fn is None:
        args._data_parser.print_help()
        return 2
    return int(fn(args) or 0)
