"""Memory layout of the training step: contiguous (NCDHW) vs ``torch.channels_last_3d`` (NDHWC) for the
3D-DLP-VC step at the paper configuration (issue 9: "channels-last-3d or other layout choices where they
measure faster").

    python bench/bench_layout.py [--res 64] [--batch 2] [--rounds 6] [--reps 3]

Two models with the same initial weights, one converted with ``model.to(memory_format=channels_last_3d)``
and fed channels-last inputs; the two steps are timed in alternating rounds (so a change of machine load hits
both), one thread, process CPU time. Prints each round's minima and the ratio channels-last / contiguous of
the medians (< 1: channels-last is faster).
"""

from __future__ import annotations

import argparse
import statistics

import common  # noqa: F401  (sys.path)
import torch
from bench_train_step import make_step
from common import alternating, print_machine, record, set_threads


def _to_channels_last(data):
    return {
        k: v.contiguous(memory_format=torch.channels_last_3d) if torch.is_tensor(v) and v.dim() == 5 else v
        for k, v in data.items()
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args(argv)
    set_threads(1)
    print_machine()
    step_c, _, _ = make_step(a.res, a.batch, False)
    step_l, model_l, data_l = make_step(a.res, a.batch, False)  # same seed: same initial weights
    model_l.to(memory_format=torch.channels_last_3d)
    data_l.update(_to_channels_last(data_l))
    step_c(), step_l()  # warm-up
    t = alternating({"contiguous": step_c, "channels_last_3d": step_l}, a.rounds, a.reps)
    cont, last = t["contiguous"], t["channels_last_3d"]
    mc, ml = statistics.median(cont), statistics.median(last)
    ratio = ml / mc
    print(
        f"{a.res}^3 b{a.batch} fp32 1 thread: median of round minima contiguous {mc:.3f} s, "
        f"channels_last_3d {ml:.3f} s -> ratio {ratio:.2f} (< 1: channels-last faster)"
    )
    return record("layout", res=a.res, batch=a.batch, contiguous_s=cont, channels_last_s=last, ratio=ratio)


if __name__ == "__main__":
    main()
