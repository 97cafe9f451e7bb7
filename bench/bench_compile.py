"""``torch.compile`` (inductor) of the training step vs eager, for the 3D-DLP-VC step at the paper
configuration (issue 9: fused kernels for the step's non-convolution work — GroupNorm + GELU, losses,
compositing — are what stands between the step and the convolution throughput).

    python bench/bench_compile.py [--res 64] [--batch 2] [--rounds 6] [--reps 1] [--mode default]

The model's forward and loss are compiled as one function (``torch.compile(fwd_loss, mode=...)``; the
backward comes from AOT autograd, the K-means prior's host sync is a graph break); the eager and compiled
steps train one model (each with its own Adam optimiser of the same settings) and are timed in alternating
rounds, one thread, process CPU time. Prints the compile time (wall and this process's CPU; inductor's
compile workers are extra processes: set ``TORCHINDUCTOR_COMPILE_THREADS=1`` on a shared machine) and the
ratio compiled / eager of the medians (< 1: compiled is faster).
"""

from __future__ import annotations

import argparse
import statistics
import time

import common  # noqa: F401  (sys.path)
import torch
from bench_train_step import make_step
from common import alternating, print_machine, record, set_threads


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--mode", default="default", help="torch.compile mode (default, max-autotune, ...)")
    a = ap.parse_args(argv)
    set_threads(1)
    print_machine()
    step_e, model, data = make_step(a.res, a.batch, False)
    opt = torch.optim.Adam(model.parameters(), lr=8e-5, eps=1e-6)

    def fwd_loss(batch):
        return model.loss(batch, model(batch))["loss"]

    compiled = torch.compile(fwd_loss, mode=None if a.mode == "default" else a.mode)

    def step_c() -> None:
        opt.zero_grad(set_to_none=True)
        compiled(data).backward()
        opt.step()

    t0, c0 = time.perf_counter(), time.process_time()
    step_c()
    compile_wall, compile_cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"compile + first step: wall {compile_wall:.1f} s, CPU (this process) {compile_cpu:.1f} s")
    step_e(), step_c()  # warm-up
    t = alternating({"eager": step_e, "compiled": step_c}, a.rounds, a.reps)
    me, mc = statistics.median(t["eager"]), statistics.median(t["compiled"])
    ratio = mc / me
    print(
        f"{a.res}^3 b{a.batch} fp32 1 thread, mode {a.mode}: median of round minima eager {me:.3f} s, "
        f"compiled {mc:.3f} s -> ratio {ratio:.2f} (< 1: compiled faster); compile {compile_wall:.0f} s wall"
    )
    return record(
        "compile",
        res=a.res,
        batch=a.batch,
        mode=a.mode,
        eager_s=t["eager"],
        compiled_s=t["compiled"],
        ratio=ratio,
        compile_wall_s=compile_wall,
    )


if __name__ == "__main__":
    main()
