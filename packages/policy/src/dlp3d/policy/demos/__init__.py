"""Scripted demonstrators and robomimic-format HDF5 demonstrations (ours and the official MimicGen files)."""

from .collect import MAX_STEPS, collect_demos, measure_success, run_episode
from .hdf5 import Demo, DemoFile, open_demos, write_demos
from .scripted import SCRIPTED_TASKS, make_scripted_policy

__all__ = [
    "MAX_STEPS",
    "SCRIPTED_TASKS",
    "Demo",
    "DemoFile",
    "collect_demos",
    "make_scripted_policy",
    "measure_success",
    "open_demos",
    "run_episode",
    "write_demos",
]
