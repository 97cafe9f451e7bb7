"""Training-step cost of 3D-DLP-VC at the paper configuration: time (wall + CPU), peak memory, FLOPs per step
and achieved FLOP/s, against the authors' implementation and the issue-9 targets.

    python bench/bench_train_step.py                       # the matrix below, one process per configuration
    python bench/bench_train_step.py --one 64,2,1,fp32     # one configuration: res,batch,threads,precision
    python bench/bench_train_step.py --quick               # 32^3 batch 2, 1 thread, fp32 + bf16

Configuration: the paper preset's voxel model (``presets.paper_model_config``, GenericShapes row: base 32
channels, fg (1, 2, 4), bg (1, 1, 1, 2, 4), hidden 256, glimpse-CNN stem stride 2) with K = 64 proposals,
M = 24 particles, glimpse ratio 0.25, patch 16³ at 64³ (8³ at 32³); a GenericShapes-like scene (table slab +
6 coloured box shells, ``voxel_model_costs.scene``); Adam; one step = zero_grad + forward + loss + backward
+ optimiser step (bf16: forward and loss under ``torch.autocast("cpu", bfloat16)``).

Each configuration runs in its own process so its peak RSS (``getrusage`` max RSS) is its own. FLOPs are
counted on the warm-up step with ``torch.utils.flop_counter.FlopCounterMode`` (convolutions, matmuls,
attention). The achieved FLOP/s is FLOPs / CPU-seconds, compared with the conv3d microbenchmark's
per-CPU-second throughput (``bench_conv.py``) of the same precision,
measured in the same process: a CPU-time ratio is what survives a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import common  # noqa: F401  (sys.path)
import torch
from common import (
    AUTHORS,
    TARGETS,
    conv_flops,
    count_flops_by_op,
    peak_rss_gb,
    print_machine,
    record,
    set_threads,
    timeit,
)

MATRIX = [  # (res, batch, threads, precision)
    (64, 2, 1, "fp32"),
    (64, 2, 2, "fp32"),
    (64, 2, 1, "bf16"),
    (64, 2, 2, "bf16"),
    (64, 4, 1, "fp32"),
    (64, 4, 1, "bf16"),
    (32, 2, 1, "fp32"),
    (32, 4, 1, "fp32"),
    (32, 4, 1, "bf16"),
]
QUICK = [(32, 2, 1, "fp32"), (32, 2, 1, "bf16")]


def paper_config(res: int, particles: int = 24):
    """The paper preset's model config (GenericShapes row) with M = ``particles`` (patch 16³ at ≥ 64³)."""
    from dlp3d.core.models.voxel.presets import paper_model_config

    cfg = paper_model_config("generic-shapes-rgb", "rgb")[0]
    return cfg.replace(n_particles=particles, patch_size=16 if res >= 64 else 8)


def make_step(res: int, batch: int, bf16: bool, particles: int = 24, proposals: int = 64):
    """(step function, model, batch) of one Adam training step of 3D-DLP-VC at ``res``³."""
    from voxel_model_costs import adam_step, scene

    from dlp3d.core.models.voxel.model import DLP3DVoxel

    torch.manual_seed(0)
    cfg = paper_config(res, particles).replace(n_proposals=proposals)
    model = DLP3DVoxel(cfg, (res, res, res)).train()
    data = scene(batch, res)
    opt = torch.optim.Adam(model.parameters(), lr=8e-5, eps=1e-6)

    def step() -> None:
        adam_step(model, data, opt, bf16)

    return step, model, data


def conv_per_cpu_s(bf16: bool) -> float:
    """Sustained conv3d TFLOP/s per CPU-second (bench_conv layers C 32 @ 32³ and C 64 @ 16³, batch 2)."""
    from bench_conv import bench

    f_tot, c_tot = 0.0, 0.0
    for C, B, S in ((32, 2, 32), (64, 2, 16)):
        f, t = bench(C, B, S, bf16, reps=2)
        f_tot, c_tot = f_tot + f, c_tot + t.cpu_min
    return f_tot / c_tot / 1e12


def run_one(res: int, batch: int, threads: int, prec: str, reps: int, particles: int = 24) -> dict:
    set_threads(threads)
    bf16 = prec == "bf16"
    step, model, _ = make_step(res, batch, bf16, particles)
    nparam = sum(p.numel() for p in model.parameters())
    by_op = count_flops_by_op(step)  # also the warm-up step
    flops, cflops = sum(by_op.values()), conv_flops(by_op)
    t = timeit(step, reps, warmup=1 if res <= 32 else 0)
    peak = peak_rss_gb()
    conv = conv_per_cpu_s(bf16)
    achieved = flops / t.cpu / 1e12  # TFLOP per CPU-second
    achieved_conv = cflops / t.cpu / 1e12  # convolution FLOPs only (a definition that no code change moves)
    rec = record(
        "train_step",
        res=res,
        batch=batch,
        threads=threads,
        precision=prec,
        particles=particles,
        params=nparam,
        flops=flops,
        conv_flops=cflops,
        flops_by_op=by_op,
        timing=t,
        peak_rss_gb=peak,
        conv_tflops_per_cpu_s=conv,
        achieved_tflops_per_cpu_s=achieved,
        achieved_conv_tflops_per_cpu_s=achieved_conv,
    )
    print(
        f"{res}^3 b{batch} M{particles} {prec} {threads}t: {t.fmt()}, "
        f"idle estimate {t.cpu / threads:.2f} s | "
        f"peak RSS {peak:.2f} GB | {flops / 1e12:.3f} TFLOP/step | {achieved:.3f} TFLOP/s per CPU-s = "
        f"{achieved / conv:.0%} of conv3d {prec} ({conv:.3f}); convolutions only {cflops / 1e12:.3f} TFLOP "
        f"-> {achieved_conv / conv:.0%} | params {nparam / 1e6:.1f} M"
    )
    return rec


# operator categories of the profile table (first match wins; matched against the aten op name)
CATEGORIES = (
    ("convolution backward", ("convolution_backward",)),
    ("convolution forward", ("convolution",)),
    ("group norm (fwd + bwd)", ("group_norm",)),
    ("GELU / sigmoid / tanh (fwd + bwd)", ("gelu", "sigmoid", "tanh", "silu")),
    (
        "matmul (linear, attention, interpolation)",
        ("aten::mm", "aten::bmm", "addmm", "baddbmm", "aten::matmul"),
    ),
    ("grid_sample (fwd + bwd)", ("grid_sampler",)),
    ("scatter / gather / index", ("scatter", "gather", "index", "take", "nonzero", "put")),
    (
        "copies, fills, layout",
        (
            "copy_",
            "fill_",
            "zero_",
            "cat",
            "stack",
            "clone",
            "contiguous",
            "_to_copy",
            "upsample",
            "constant_pad",
            "flip",
            "repeat",
            "expand",
        ),
    ),
    (
        "element-wise arithmetic",
        (
            "aten::add",
            "aten::sub",
            "aten::mul",
            "aten::div",
            "pow",
            "exp",
            "log",
            "sqrt",
            "rsqrt",
            "where",
            "clamp",
            "abs",
            "neg",
            "lerp",
            "addcmul",
            "addcdiv",
            "maximum",
            "minimum",
            "square",
            "reciprocal",
            "aten::eq",
            "aten::ne",
            "aten::gt",
            "aten::lt",
            "aten::ge",
            "aten::le",
            "bitwise",
            "logical",
            "sign",
        ),
    ),
    (
        "reductions",
        (
            "sum",
            "mean",
            "amax",
            "amin",
            "aten::max",
            "aten::min",
            "argmax",
            "argmin",
            "norm",
            "cumsum",
            "topk",
            "sort",
            "softmax",
            "var",
            "std",
            "all",
            "any",
        ),
    ),
)


def _category(key: str) -> str:
    for name, pats in CATEGORIES:
        if any(p in key for p in pats):
            return name
    return "other (allocation, views, optimiser glue, ...)"


def profile(res: int, batch: int, threads: int, prec: str, top: int = 15) -> None:
    """Where one step's CPU time goes: operator categories and the ``top`` operators by self CPU time
    (``torch.profiler``; the profiler's own overhead inflates every share a little)."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as tprofile

    set_threads(threads)
    step, _, _ = make_step(res, batch, prec == "bf16")
    step()
    step()
    with tprofile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    ev = [e for e in prof.key_averages() if e.key.startswith("aten::")]
    total = sum(e.self_cpu_time_total for e in ev)
    cats: dict[str, float] = {}
    for e in ev:
        cats[_category(e.key)] = cats.get(_category(e.key), 0.0) + e.self_cpu_time_total
    conv = cats.get("convolution forward", 0.0) + cats.get("convolution backward", 0.0)
    print(
        f"profile {res}^3 b{batch} {prec} {threads}t: self CPU of aten ops {total / 1e6:.2f} s (profiled), "
        f"convolutions {conv / total:.0%}"
    )
    print("  | operator category | self CPU ms | share |\n  |---|---|---|")
    for name, v in sorted(cats.items(), key=lambda kv: -kv[1]):
        print(f"  | {name} | {v / 1e3:.0f} | {v / total:.1%} |")
    print("  top operators:")
    for e in sorted(ev, key=lambda e: -e.self_cpu_time_total)[:top]:
        print(
            f"  {e.key:<40} {e.self_cpu_time_total / 1e3:9.1f} ms  {e.self_cpu_time_total / total:6.1%}  "
            f"x{e.count}  [{_category(e.key)}]"
        )
    record(
        "train_step_profile",
        res=res,
        batch=batch,
        threads=threads,
        precision=prec,
        conv_share=conv / total,
        category_ms={k: v / 1e3 for k, v in cats.items()},
    )


def report(recs: list[dict]) -> None:
    """Ratios: vs the authors, vs the targets, bf16 / fp32, 2 threads / 1 thread."""
    by = {(r["res"], r["batch"], r["threads"], r["precision"]): r for r in recs}
    print("\nratios (CPU-time based; 'idle' = CPU / threads):")
    for (res, batch, thr, prec), r in sorted(by.items()):
        cpu, wall = r["timing"]["cpu"], r["timing"]["wall"]
        line = f"  {res}^3 b{batch} {prec} {thr}t: CPU {cpu:.2f} s, wall {wall:.2f} s, "
        line += f"peak {r['peak_rss_gb']:.2f} GB"
        ref = AUTHORS["step"].get((res, batch))
        if ref and thr == 1:
            (lo_hi, mem) = ref
            if lo_hi:
                line += f" | authors {lo_hi[0]:g}-{lo_hi[1]:g} s/step: "
                line += f"{lo_hi[0] / cpu:.1f}-{lo_hi[1] / cpu:.1f}x faster"
            line += f"; memory {mem / r['peak_rss_gb']:.1f}x less than their {mem} GB"
        fl = AUTHORS["flops_tflop"].get((res, batch))
        if fl:
            line += (
                f" | FLOPs {r['flops'] / 1e12:.3f} vs their {fl} TFLOP ({fl * 1e12 / r['flops']:.1f}x fewer)"
            )
        print(line)
        if (res, batch, 1, "fp32") in by and prec == "bf16" and thr == 1:
            print(
                f"    bf16 / fp32 (1 thread, CPU): {cpu / by[(res, batch, 1, 'fp32')]['timing']['cpu']:.2f}"
            )
        if thr == 2 and (res, batch, 1, prec) in by:
            one = by[(res, batch, 1, prec)]["timing"]
            print(
                f"    2 threads / 1 thread: CPU {cpu / one['cpu']:.2f} (1.0 = perfect scaling), "
                f"wall {wall / one['wall']:.2f} (loaded machine)"
            )
    # On a loaded machine the 2-thread CPU time is inflated by OpenMP threads spin-waiting for each other, so
    # the idle 2-thread wall time is bracketed with the 1-thread CPU time: between CPU_1t / 2 (perfect
    # scaling) and CPU_1t (no speed-up from the second core).
    for prec, key in (("fp32", "step_64_b2_2t_fp32_s"), ("bf16", "step_64_b2_2t_bf16_s")):
        r1, r2 = by.get((64, 2, 1, prec)), by.get((64, 2, 2, prec))
        if r1:
            c1, tgt = r1["timing"]["cpu"], TARGETS[key]
            verdict = "met" if c1 <= tgt else ("met if the 2 threads scale" if c1 / 2 <= tgt else "NOT met")
            wall2 = f"{r2['timing']['wall']:.2f} s" if r2 else "not run"
            print(
                f"  target 64^3 b2 2 threads {prec} <= {tgt:g} s: idle 2-thread estimate "
                f"{c1 / 2:.2f}-{c1:.2f} s (1-thread CPU / 2 .. 1-thread CPU) -> {verdict} "
                f"(CPU-time estimate; measured 2-thread wall on the loaded machine {wall2})"
            )
    r = by.get((64, 2, 1, "fp32"))
    if r:
        pk = r["peak_rss_gb"]
        print(
            f"  target peak memory 64^3 b2 <= {TARGETS['peak_64_b2_gb']} GB: {pk:.2f} GB -> "
            f"{'met' if pk <= TARGETS['peak_64_b2_gb'] else 'NOT met'}"
        )
        frac = r["achieved_tflops_per_cpu_s"] / r["conv_tflops_per_cpu_s"]
        cfrac = r.get("achieved_conv_tflops_per_cpu_s", float("nan")) / r["conv_tflops_per_cpu_s"]
        print(
            f"  target achieved fp32 FLOP/s >= 60% of conv3d: {frac:.0%} "
            f"(convolution FLOPs only: {cfrac:.0%}) -> {'met' if frac >= 0.6 else 'NOT met'}"
        )
    print("  masked PSNR (bf16 vs fp32 after the same training): bench/README.md (dlp3d-eval recon runs)")


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--one", help="one configuration res,batch,threads,precision (run in this process)")
    ap.add_argument("--reps", type=int, default=2, help="timed steps per configuration (median)")
    ap.add_argument("--particles", type=int, default=24)
    ap.add_argument("--quick", action="store_true", help="32^3 batch 2, 1 thread, fp32 and bf16")
    ap.add_argument("--only", help="subset of the matrix: comma-separated indices (0-based)")
    ap.add_argument(
        "--profile", help="res,batch,threads,precision: top operators of one step (torch.profiler)"
    )
    ap.add_argument("--from-jsonl", type=Path, help="only print the ratios of saved train_step records")
    a = ap.parse_args(argv)
    if a.from_jsonl:
        lines = a.from_jsonl.read_text().splitlines()
        recs = [r for r in map(json.loads, lines) if r["kind"] == "train_step"]
        report(recs)
        return recs
    if a.profile:
        res, batch, thr, prec = a.profile.split(",")
        profile(int(res), int(batch), int(thr), prec)
        return []
    if a.one:
        res, batch, thr, prec = a.one.split(",")
        rec = run_one(int(res), int(batch), int(thr), prec, a.reps, a.particles)
        print("JSON " + json.dumps(rec))
        return [rec]
    print_machine()
    matrix = QUICK if a.quick else MATRIX
    if a.only:
        matrix = [matrix[int(i)] for i in a.only.split(",")]
    recs = []
    for res, batch, thr, prec in matrix:
        cmd = [
            sys.executable,
            __file__,
            "--one",
            f"{res},{batch},{thr},{prec}",
            "--reps",
            str(a.reps),
            "--particles",
            str(a.particles),
        ]
        out = subprocess.run(cmd, capture_output=True, text=True)
        for line in out.stdout.splitlines():
            if line.startswith("JSON "):
                recs.append(json.loads(line[5:]))
            else:
                print(line, flush=True)
        if out.returncode:
            print(out.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"configuration {res},{batch},{thr},{prec} failed (exit {out.returncode})")
    report(recs)
    return recs


if __name__ == "__main__":
    main()
