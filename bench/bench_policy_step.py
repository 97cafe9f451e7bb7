"""EC-Diffuser training step (the cost that decides how long a policy can be trained on a CPU budget).

    python bench/bench_policy_step.py [--particles 2,12,24] [--batch 16,64] [--preset cpu] [--bf16]
                                      [--compile] [--threads 1] [--reps 5] [--quick]

One step is what ``dlp3d.policy.ec_diffuser.training`` does per iteration: draw a batch of windows, the
diffusion loss (forward), backward, gradient clipping, AdamW and the EMA update. Tokens as for 3D-DLP-VC
particles of width F = 12 (the oracle's M = 2 tokens are width 6; the width barely changes the cost), proprio
10, background z_bg 4, actions 7, horizon 16 (the stack task), no language. The sequence is
``H · (2 + [G > 0] + M)`` tokens: 240 at M = 12, so attention and the per-token MLPs both grow with M.

Reported per configuration: seconds per step (median, wall and process CPU), FLOPs per step counted by
``FlopCounterMode`` (matmuls and attention, forward and backward; element-wise ops not counted; the CPU
flash-attention kernels, which it does not know, with PyTorch's own attention formulas:
``common.cpu_attention_flop_formulas``; before 2026-12-22 they were counted as 0), the
achieved FLOP/s (from the fastest repetition's process CPU time: on a shared machine neighbours slow some
repetitions by up to a third, and the reference below is a fastest call too, so limit meets limit; the
median's rate is recorded as well), and that as a fraction of a fp32 matmul microbenchmark at the model's
own width (``[B·S, d] @ [d, 4d]``, the MLP's first layer), run in the same process at each configuration's
row count: the fraction is taken against the *best* of those rates (the machine's matmul rate at this width;
a single shape's rate varies with its row count and from run to run, by up to 1.6x on an idle machine), and
the same-shape fraction is printed too. The target is >= 60 % (issue 21).
``--bf16`` adds the same step under bf16 autocast; on a CPU without native bf16 (no AMX / AVX-512-BF16) it is
emulated and much slower, which this prints rather than hides.
``--compile`` adds the same step with the denoiser compiled as the trainer does with ``policy.train.compile``
(``nn.Module.compile``, inductor; needs a C++ compiler): its compile time, its speed-up over eager as the
median of per-round ratios in 4 alternating rounds (load on a shared host comes in phases of tens of seconds
that would otherwise land on one side), and its fraction of the same reference (the FLOPs are the eager
step's: compiling changes how the work runs, not what it is).
"""

from __future__ import annotations

import argparse
import statistics
import time

import common  # noqa: F401  (sys.path)
import torch
from common import (
    TARGETS,
    add_timing_args,
    alternating,
    count_flops,
    machine,
    print_machine,
    ratio,
    record,
    set_threads,
    timeit,
    timing_choice,
)

from dlp3d.policy.ec_diffuser.configuration_ec_diffuser import get_policy_preset
from dlp3d.policy.ec_diffuser.modeling_ec_diffuser import ECDiffuserPolicy
from dlp3d.policy.ec_diffuser.windows import WindowSampler

F_PARTICLE, PROPRIO, BG, ACTION = 12, 10, 4, 7


def episodes(m: int, n_eps: int = 8, length: int = 120) -> list[dict[str, torch.Tensor]]:
    """Synthetic token episodes (the step's cost does not depend on the values)."""
    g = torch.Generator().manual_seed(0)
    return [
        {
            "action": torch.randn(length, ACTION, generator=g),
            "particles": torch.randn(length, m, F_PARTICLE, generator=g),
            "proprio": torch.randn(length, PROPRIO, generator=g),
            "bg": torch.randn(length, BG, generator=g),
        }
        for _ in range(n_eps)
    ]


def make_step(preset: str, task: str, m: int, batch: int, bf16: bool, compiled: bool = False):
    """(step callable, policy, sequence length) of one training iteration at this configuration."""
    cfg, tcfg = get_policy_preset(preset, task)
    cfg = cfg.replace(particle_dim=F_PARTICLE, bg_dim=BG, proprio_dim=PROPRIO, action_dim=ACTION)
    torch.manual_seed(0)
    policy = ECDiffuserPolicy(cfg).train()
    if compiled:
        for name in policy.compile_modules:
            getattr(policy, name).compile()
    windows = WindowSampler(episodes(m), cfg.horizon)
    policy.normalizer.fit(windows.episodes())
    policy.update_ema(0.0)
    opt = torch.optim.AdamW(policy.denoiser.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    state = {"step": 0}

    def step() -> None:
        g = torch.Generator().manual_seed(state["step"])
        state["step"] += 1
        idx = torch.randint(0, len(windows), (batch,), generator=g)
        b = windows.batch(idx, generator=g)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = policy.compute_loss(b, generator=g)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if tcfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(policy.denoiser.parameters(), tcfg.grad_clip)
        opt.step()
        policy.update_ema(tcfg.ema_decay)

    seq = cfg.horizon * (2 + (1 if BG else 0) + m)
    return step, policy, seq


def matmul_rate(rows: int, d: int, reps: int) -> float:
    """Best fp32 FLOP/s of ``[rows, d] @ [d, 4d]`` (the MLP's first layer at the model's width): the fastest
    of ``max(reps, 5) * 4`` calls (a limit, so the fastest call, not the median)."""
    a, w = torch.randn(rows, d), torch.randn(d, 4 * d)
    t = timeit(lambda: a @ w, max(reps, 5) * 4)
    return 2.0 * rows * d * 4 * d / t.cpu_min


def trace(a: argparse.Namespace) -> list[dict]:
    """CPU milliseconds of ``a.trace`` consecutive steps (after 5 untimed) of the first configuration."""
    set_threads(int(a.threads.split(",")[0]))
    m, b = int(a.particles.split(",")[0]), int(a.batch.split(",")[0])
    step, _, _ = make_step(a.preset, a.task, m, b, bf16=False)
    for _ in range(5):
        step()
    ms = []
    for _ in range(a.trace):
        c0 = time.process_time()
        step()
        ms.append((time.process_time() - c0) * 1e3)
    print(f"step {a.preset} M {m} batch {b}, CPU ms of {a.trace} consecutive steps:")
    print(" ".join(f"{x:.0f}" for x in ms))
    print(f"fastest {min(ms):.1f}, median {statistics.median(ms):.1f}, slowest {max(ms):.1f} ms")
    return [record("policy_step_trace", preset=a.preset, particles=m, batch=b, cpu_ms=ms)]


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu", help="policy preset (model width / depth)")
    ap.add_argument("--task", default="stack")
    ap.add_argument("--particles", default="2,12,24", help="M values, comma separated")
    ap.add_argument("--batch", default="16,64", help="batch sizes, comma separated")
    ap.add_argument("--bf16", action="store_true", help="also time the step under bf16 autocast")
    ap.add_argument(
        "--compile", action="store_true", help="also time the step with the denoiser compiled (inductor)"
    )
    ap.add_argument(
        "--trace",
        type=int,
        default=0,
        metavar="STEPS",
        help="only time STEPS consecutive steps of the first configuration and print each one's CPU ms "
        "(shows whether the host's speed comes in phases)",
    )
    add_timing_args(ap, "1 thread, 3 repetitions, M = 12, batch 16", threads="1")
    a = ap.parse_args(argv)
    print_machine()
    if a.trace:
        return trace(a)
    native_bf16 = machine()["amx_bf16"] or machine()["avx512_bf16"]
    threads, reps = timing_choice(a)
    ms = [12] if a.quick else [int(s) for s in a.particles.split(",")]
    bs = [16] if a.quick else [int(s) for s in a.batch.split(",")]
    recs = []
    for thr in threads:
        set_threads(thr)
        for m in ms:
            for b in bs:
                step, policy, seq = make_step(a.preset, a.task, m, b, bf16=False)
                flops = count_flops(step)
                t = timeit(step, reps)
                d = policy.cfg.hidden_dim
                peak = matmul_rate(b * seq, d, reps)
                extra, compiled_note, fastest = {}, "", t.cpu_min
                if a.compile:  # alternating rounds: a phase of load on the host hits both
                    stepc, _, _ = make_step(a.preset, a.task, m, b, bf16=False, compiled=True)
                    t_start = time.time()
                    stepc()  # compiles
                    extra["compile_s"] = time.time() - t_start
                    for _ in range(2):
                        stepc()
                    alt = alternating({"eager": step, "compiled": stepc}, rounds=4, reps=max(2, reps // 2))
                    speedup = statistics.median(e / c for e, c in zip(alt["eager"], alt["compiled"]))
                    fastest = min(fastest, *alt["eager"])  # as many chances as the compiled step had
                    extra |= {
                        "rounds": alt,
                        "speedup_compiled": speedup,
                        "flops_per_s_compiled": flops / min(alt["compiled"]),
                    }
                    compiled_note = (
                        f"; compiled: fastest {min(alt['compiled']) * 1e3:.1f} ms, speed-up over eager "
                        f"{speedup:.2f}x (median of 4 alternating rounds), compile {extra['compile_s']:.0f} s"
                    )
                rate = flops / fastest
                rec = {
                    "preset": a.preset,
                    "particles": m,
                    "batch": b,
                    "threads": thr,
                    "seq": seq,
                    "flops": flops,
                    "flops_per_s": rate,
                    "flops_per_s_median": flops / t.cpu,
                    "matmul_flops_per_s": peak,
                    "fraction_same_shape": rate / peak,
                    "timing": t,
                    **extra,
                }
                line = (
                    f"step {a.preset} M {m:>2} batch {b:>2} {thr}t (S {seq}): {t.fmt('ms')}; "
                    f"fastest {fastest * 1e3:.1f} ms; {flops / 1e9:.2f} GFLOP/step, "
                    f"{rate / 1e9:.1f} GFLOP/s = "
                    f"{rate / peak:.0%} of the same-shape matmul ({peak / 1e9:.1f} GFLOP/s){compiled_note}"
                )
                if a.bf16:
                    step16, _, _ = make_step(a.preset, a.task, m, b, bf16=True)
                    t16 = timeit(step16, reps)
                    rec["timing_bf16"] = t16
                    line += f"; bf16 autocast {t16.fmt('ms')} ({ratio(t.cpu, t16.cpu)} of fp32"
                    line += ", native bf16)" if native_bf16 else ", emulated: no AMX / AVX-512-BF16)"
                recs.append(rec)
                print(line, flush=True)
    best = max(r["matmul_flops_per_s"] for r in recs)
    target = TARGETS["flops_fraction_fp32"]
    print(f"against the best same-width matmul of this run ({best / 1e9:.1f} GFLOP/s), target {target:.0%}:")
    out = []
    for r in recs:
        r["matmul_best_flops_per_s"] = best
        r["fraction"] = r["flops_per_s"] / best
        verdict = "met" if r["fraction"] >= target else "NOT met"
        where = f"M {r['particles']:>2} batch {r['batch']:>2} {r['threads']}t"
        msg = f"  {where}: {r['fraction']:.0%} ({verdict})"
        if "flops_per_s_compiled" in r:
            r["fraction_compiled"] = r["flops_per_s_compiled"] / best
            verdict = "met" if r["fraction_compiled"] >= target else "NOT met"
            msg += f"; compiled {r['fraction_compiled']:.0%} ({verdict})"
        print(msg)
        out.append(record("policy_step", **r))
    return out


if __name__ == "__main__":
    main()
