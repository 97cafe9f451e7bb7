"""Conv3d microbenchmark: the machine's sustained 3D-convolution throughput (fp32 and bf16 autocast) at >= 32
channels, the yardstick for the model's achieved FLOP/s (``bench_train_step.py``).

    python bench/bench_conv.py [--threads 1,2] [--reps 3] [--quick]

Layers: 3x3x3, stride 1, padding 1, Cin = Cout = C on a [B, C, S, S, S] tensor (the shapes of the model's
glimpse / volume CNNs). FLOPs = 2 · Cin · Cout · 27 · B · S³ per forward (multiply-add = 2). Reports, per
thread count and precision, TFLOP/s of wall time and TFLOP/s per CPU-second (the per-core throughput; times
the thread count it is the idle-machine figure when the threads scale), and the bf16 / fp32 ratio.
"""

from __future__ import annotations

import argparse

import common  # noqa: F401  (sys.path)
import torch
from common import print_machine, record, set_threads, timeit

LAYERS = [  # (C, B, S)
    (32, 2, 32),
    (64, 2, 16),
    (64, 4, 16),
    (128, 4, 8),
]


def bench(C: int, B: int, S: int, bf16: bool, reps: int):
    conv = torch.nn.Conv3d(C, C, 3, padding=1)
    x = torch.randn(B, C, S, S, S)
    flops = 2.0 * C * C * 27 * B * S**3

    def run():
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            conv(x)

    t = timeit(run, reps, warmup=1)
    return flops, t


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts (default 1,2)")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="two layers, 2 repetitions")
    a = ap.parse_args(argv)
    print_machine()
    layers = LAYERS[:2] if a.quick else LAYERS
    reps = 2 if a.quick else a.reps
    summary: dict = {}
    print(
        f"{'thr':>3} {'prec':>5} {'C':>4} {'B':>2} {'S':>3} {'GFLOP':>7} {'wall ms':>8} {'cpu ms':>8} "
        f"{'TF/s wall':>9} {'TF/s per cpu-s':>14}"
    )
    for thr in [int(s) for s in a.threads.split(",")]:
        set_threads(thr)
        for bf16 in (False, True):
            prec = "bf16" if bf16 else "fp32"
            tot_f, tot_w, tot_c = 0.0, 0.0, 0.0
            for C, B, S in layers:
                f, t = bench(C, B, S, bf16, reps)
                tot_f, tot_w, tot_c = tot_f + f, tot_w + t.wall_min, tot_c + t.cpu_min
                print(
                    f"{thr:>3} {prec:>5} {C:>4} {B:>2} {S:>3} {f / 1e9:7.2f} {t.wall_min * 1e3:8.1f} "
                    f"{t.cpu_min * 1e3:8.1f} {f / t.wall_min / 1e12:9.3f} {f / t.cpu_min / 1e12:14.3f}"
                )
                record("conv", threads=thr, precision=prec, C=C, B=B, S=S, flops=f, timing=t)
            summary[(thr, prec)] = (tot_f / tot_w / 1e12, tot_f / tot_c / 1e12)
    print("sustained (all layers, best of reps):")
    for (thr, prec), (tw, tc) in summary.items():
        print(
            f"  {thr} thread(s) {prec}: {tw:.3f} TFLOP/s wall, {tc:.3f} TFLOP/s per CPU-second "
            f"(idle-machine estimate {tc * thr:.3f} TFLOP/s)"
        )
        record("conv_summary", threads=thr, precision=prec, tflops_wall=tw, tflops_per_cpu_s=tc)
    for thr in sorted({k[0] for k in summary}):
        if (thr, "fp32") in summary and (thr, "bf16") in summary:
            print(
                f"  bf16 / fp32 ({thr} thread(s)): "
                f"{summary[(thr, 'bf16')][1] / summary[(thr, 'fp32')][1]:.2f}x "
                f"per CPU-second"
            )
    print("reference (issue 9): ~0.1 TFLOP/s fp32 per core, ~0.2 fp32 and ~0.65 bf16 with both cores")
    return summary


if __name__ == "__main__":
    main()
