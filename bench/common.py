"""Shared helpers of the benchmarks in ``bench/``: timing (wall + process CPU), peak memory, FLOP counting,
machine description, the authors' reference figures and a JSON-lines result log.

Why CPU time: this machine is shared (2 cores, often a load average of 20+), so wall-clock times are
inflated several-fold. The process CPU time (``time.process_time``: user + system of every thread of this
process) is what the work costs: with one thread it is about the wall time on an idle machine; with T
threads the idle wall time is about CPU / T for work that parallelises (less speed-up otherwise).
Every figure is therefore reported as both ``wall`` and ``cpu`` together with the thread count.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from dlp3d.core.allocator import tune_malloc

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
if str(BENCH_DIR) not in sys.path:  # so `import common` / `import voxel_model_costs` work from anywhere
    sys.path.insert(0, str(BENCH_DIR))

# The authors' implementation on this machine kind (shared/reference/environment.md), RGB voxels, K 64, M 24.
AUTHORS = {
    # (res, batch): (s/step one thread (lo, hi), peak RSS GB)
    "step": {
        (64, 2): ((24.0, 28.0), 4.7),
        (64, 4): (None, 8.5),
        (32, 2): ((2.7, 3.0), 1.2),
        (32, 4): ((5.9, 6.3), 1.7),
    },
    "step_2threads": {(64, 2): (15.0, 19.0), (32, 4): (5.3, 5.3)},
    "flops_tflop": {(64, 2): 1.20, (32, 4): 0.28},
    "kmeans_64_b4_s": (1.2, 2.0),
}

# The targets of issue 9 (measured here).
TARGETS = {
    "step_64_b2_2t_fp32_s": 8.0,
    "step_64_b2_2t_bf16_s": 3.0,
    "peak_64_b2_gb": 1.5,
    "kmeans_64_b4_s": 0.1,
    "encode_64_ms": 50.0,
    "flops_fraction_fp32": 0.60,
}


@dataclass
class Timing:
    """Median wall and process-CPU seconds of ``reps`` runs (after ``warmup`` untimed runs), with the
    torch intra-op thread count they ran with."""

    wall: float
    cpu: float
    threads: int
    reps: int
    wall_min: float
    cpu_min: float

    def idle_wall_estimate(self, speedup: float | None = None) -> float:
        """Wall seconds on an idle machine, estimated from CPU time: CPU / threads (perfect scaling) unless
        a measured ``speedup`` is given."""
        return self.cpu / (speedup if speedup else self.threads)

    def fmt(self, unit: str = "s") -> str:
        f = 1e3 if unit == "ms" else 1.0
        return f"wall {self.wall * f:.3g} {unit}, CPU {self.cpu * f:.3g} {unit} ({self.threads} thread(s))"


def timeit(fn: Callable[[], object], reps: int, warmup: int = 1) -> Timing:
    """Times ``fn`` ``reps`` times after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    ws, cs = [], []
    for _ in range(max(1, reps)):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ws.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return Timing(
        statistics.median(ws), statistics.median(cs), torch.get_num_threads(), len(ws), min(ws), min(cs)
    )


def alternating(steps: dict[str, Callable[[], object]], rounds: int, reps: int) -> dict[str, list[float]]:
    """Times each of ``steps`` (name -> function) in alternating rounds, so that a change of machine load hits
    all of them; returns each one's per-round minimum of process CPU seconds (``reps`` runs per round), and
    prints each round."""
    out: dict[str, list[float]] = {k: [] for k in steps}
    for r in range(rounds):
        for k, fn in steps.items():
            out[k].append(timeit(fn, reps, warmup=0).cpu_min)
        print(f"round {r}: " + ", ".join(f"{k} {v[-1]:.3f} s CPU" for k, v in out.items()), flush=True)
    return out


def peak_rss_gb() -> float:
    """Peak resident set size of this process so far (``getrusage`` max RSS), in GB (1e9 bytes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9


def rss_gb() -> float:
    """Current resident set size (from /proc/self/statm), GB."""
    try:
        pages = int(Path("/proc/self/statm").read_text().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 1e9
    except OSError:
        return float("nan")


def count_flops(fn: Callable[[], object]) -> float:
    """FLOPs of one call of ``fn`` counted by ``torch.utils.flop_counter.FlopCounterMode`` (convolutions,
    matmuls, attention; element-wise ops are not counted). Runs ``fn`` once."""

    return sum(count_flops_by_op(fn).values())


def cpu_attention_flop_formulas() -> dict:
    """FLOP formulas for the CPU flash-attention kernels, which ``FlopCounterMode`` does not register (it
    counts them as 0, so an attention model's FLOPs were undercounted on a CPU): PyTorch's own scaled-dot-
    product formulas, as it uses for the CUDA kernels — forward ``Q K^T`` and ``P V``; backward the score
    recomputation and the four gradient products (2.5x the forward)."""
    from torch.utils.flop_counter import sdpa_backward_flop_count, sdpa_flop_count

    aten = torch.ops.aten

    def fwd(query, key, value, *args, **kwargs) -> int:
        return sdpa_flop_count(query, key, value)

    def bwd(grad_out, query, key, value, *args, **kwargs) -> int:
        return sdpa_backward_flop_count(grad_out, query, key, value)

    return {
        aten._scaled_dot_product_flash_attention_for_cpu: fwd,
        aten._scaled_dot_product_flash_attention_for_cpu_backward: bwd,
    }


def count_flops_by_op(fn: Callable[[], object]) -> dict[str, float]:
    """FLOPs of one call of ``fn`` per aten op (``FlopCounterMode``, e.g. ``convolution``,
    ``convolution_backward``, ``bmm``, ``addmm``, and the CPU attention kernels with
    :func:`cpu_attention_flop_formulas`). Runs ``fn`` once."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False, custom_mapping=cpu_attention_flop_formulas()) as fc:
        fn()
    counts = fc.get_flop_counts().get("Global", {})
    return {str(op).removeprefix("aten."): float(n) for op, n in counts.items()}


def conv_flops(by_op: dict[str, float]) -> float:
    """The convolution FLOPs (forward + backward) of a :func:`count_flops_by_op` result."""
    return sum(n for op, n in by_op.items() if op.startswith("convolution"))


def add_timing_args(ap, quick_help: str, threads: str = "1,2", reps: int = 5) -> None:
    """``--threads`` (comma list), ``--reps`` and ``--quick`` (1 thread, 3 repetitions) of a benchmark."""
    ap.add_argument("--threads", default=threads)
    ap.add_argument("--reps", type=int, default=reps)
    ap.add_argument("--quick", action="store_true", help=quick_help)


def timing_choice(a) -> tuple[list[int], int]:
    """(thread counts, repetitions) from :func:`add_timing_args`' options: ``--quick`` → ([1], 3)."""
    if a.quick:
        return [1], 3
    return [int(s) for s in a.threads.split(",")], a.reps


def set_threads(n: int) -> None:
    tune_malloc()  # as the trainer does (dlp3d.core.allocator; DLP3D_MALLOC=default measures without it)
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # already set (interop threads can be set once per process)
        pass


def machine() -> dict:
    """The machine these figures come from."""
    model = platform.processor() or "?"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "amx_bf16": " amx_bf16" in flags,
        "avx512_bf16": " avx512_bf16" in flags,
        "torch": torch.__version__,
        "load_avg": os.getloadavg(),
        "malloc_tuned": tune_malloc(),
    }


def print_machine() -> None:
    m = machine()
    la = ", ".join(f"{v:.1f}" for v in m["load_avg"])
    print(
        f"machine: {m['cpu']}, {m['cores']} cores, AMX-bf16 {m['amx_bf16']}, torch {m['torch']}, "
        f"load average {la}, malloc tuned {m['malloc_tuned']}"
    )


def record(kind: str, **fields) -> dict:
    """Appends one result (``kind`` + fields) to ``$DLP3D_BENCH_JSON`` (JSON lines) if set; returns it."""
    rec = {"kind": kind, **{k: (asdict(v) if isinstance(v, Timing) else v) for k, v in fields.items()}}
    path = os.environ.get("DLP3D_BENCH_JSON")
    if path:
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")
    return rec


def ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}x" if b else "n/a"
