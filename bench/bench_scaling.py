"""How the 3D-DLP-VC training step grows with grid resolution (32³ → 64³ → 128³, M 24) and with the number
of particles (M 8 → 40 at 64³): CPU time, wall time, FLOPs and peak memory; writes a plot.

    python bench/bench_scaling.py [--batch 1] [--reps 1] [--out bench/results/scaling.png] [--quick]

Every point is one ``bench_train_step.py --one`` process (fp32, 1 thread, paper configuration, its own peak
RSS). The plot shows CPU seconds per step (≈ idle single-thread wall time) and peak RSS against the number
of voxels and against M, with the voxel-proportional line through the 64³ point for reference.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import common  # noqa: F401  (sys.path)
from common import BENCH_DIR, print_machine, record

RES = (32, 64, 128)
MS = (8, 16, 24, 32, 40)


def point(res: int, batch: int, m: int, reps: int) -> dict:
    cmd = [
        sys.executable,
        str(BENCH_DIR / "bench_train_step.py"),
        "--one",
        f"{res},{batch},1,fp32",
        "--reps",
        str(reps),
        "--particles",
        str(m),
    ]
    out = subprocess.run(cmd, capture_output=True, text=True)
    if out.returncode:
        raise SystemExit(f"scaling point {res}^3 M {m} failed:\n{out.stderr[-2000:]}")
    rec = next(json.loads(line[5:]) for line in out.stdout.splitlines() if line.startswith("JSON "))
    t = rec["timing"]
    print(
        f"  {res:>3}^3 M {m:>2} b{batch}: CPU {t['cpu']:.2f} s, wall {t['wall']:.2f} s, "
        f"{rec['flops'] / 1e9:.1f} GFLOP, peak RSS {rec['peak_rss_gb']:.2f} GB",
        flush=True,
    )
    return rec


def plot(res_recs: list[dict], m_recs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    vox = [r["res"] ** 3 for r in res_recs]
    cpu = [r["timing"]["cpu"] for r in res_recs]
    ax[0].loglog(vox, cpu, "o-", label="CPU s / step (fp32, 1 thread)")
    ax[0].loglog(
        vox, [r["timing"]["wall"] for r in res_recs], "x:", color="gray", label="wall (loaded machine)"
    )
    i64 = next((i for i, r in enumerate(res_recs) if r["res"] == 64), None)
    if i64 is not None:
        ax[0].loglog(
            vox, [cpu[i64] * v / vox[i64] for v in vox], "--", color="k", alpha=0.4, label="∝ voxels"
        )
    ax[0].set_xticks(vox, [f"{r['res']}³" for r in res_recs])
    ax[0].set_xlabel("grid")
    ax[0].set_ylabel("seconds per training step")
    ax[0].set_title(f"resolution (M {res_recs[0]['particles']}, batch {res_recs[0]['batch']})")
    ax[0].legend(fontsize=8)
    ms = [r["particles"] for r in m_recs]
    ax[1].plot(ms, [r["timing"]["cpu"] for r in m_recs], "o-", label="CPU s / step")
    ax[1].plot(ms, [r["timing"]["wall"] for r in m_recs], "x:", color="gray", label="wall (loaded)")
    ax[1].set_xlabel("particles M")
    ax[1].set_ylabel("seconds per training step")
    ax[1].set_title(f"particles ({m_recs[0]['res']}³, batch {m_recs[0]['batch']})" if m_recs else "particles")
    ax[1].legend(fontsize=8)
    ax[2].semilogx(vox, [r["peak_rss_gb"] for r in res_recs], "o-", label="vs grid (M 24)")
    ax[2].set_xticks(vox, [f"{r['res']}³" for r in res_recs])
    ax2 = ax[2].twiny()
    ax2.plot(ms, [r["peak_rss_gb"] for r in m_recs], "s--", color="C1", label="vs M (64³)")
    ax2.set_xlabel("particles M")
    ax[2].set_ylabel("peak RSS (GB)")
    ax[2].set_xlabel("grid")
    ax[2].set_title("peak memory")
    h1, l1 = ax[2].get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax[2].legend(h1 + h2, l1 + l2, fontsize=8)
    fig.suptitle("3D-DLP-VC training step, paper configuration (K 64, glimpse 0.25), fp32, 1 thread")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)  # atomic
    print(f"plot: {path}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--out", type=Path, default=BENCH_DIR / "results" / "scaling.png")
    ap.add_argument("--quick", action="store_true", help="16³/32³ and M 8/24 at 32³ (seconds)")
    a = ap.parse_args(argv)
    print_machine()
    res_list, ms, m_res = ((16, 32), (8, 24), 32) if a.quick else (RES, MS, 64)
    print("resolution:")
    res_recs = [point(r, a.batch, 24, a.reps) for r in res_list]
    print(f"particles at {m_res}^3:")
    m_recs = [next((r for r in res_recs if r["res"] == m_res), None) if m == 24 else None for m in ms]
    m_recs = [r if r is not None else point(m_res, a.batch, m, a.reps) for r, m in zip(m_recs, ms)]
    for lo, hi in zip(res_recs, res_recs[1:]):
        print(
            f"  {lo['res']}^3 -> {hi['res']}^3 ({(hi['res'] / lo['res']) ** 3:.0f}x voxels): CPU "
            f"{hi['timing']['cpu'] / lo['timing']['cpu']:.2f}x, FLOPs {hi['flops'] / lo['flops']:.2f}x, "
            f"peak RSS {hi['peak_rss_gb'] / lo['peak_rss_gb']:.2f}x"
        )
    a8, a40 = m_recs[0], m_recs[-1]
    print(
        f"  M {a8['particles']} -> {a40['particles']}: "
        f"CPU {a40['timing']['cpu'] / a8['timing']['cpu']:.2f}x, "
        f"FLOPs {a40['flops'] / a8['flops']:.2f}x, peak RSS {a40['peak_rss_gb'] / a8['peak_rss_gb']:.2f}x"
    )
    record("scaling", by_res=res_recs, by_m=m_recs)
    plot(res_recs, m_recs, a.out)


if __name__ == "__main__":
    main()
