"""EC-Diffuser planning latency per replan (full ancestral DDPM sampling of one window, inpainting the
observation at every step), for the ``cpu`` and ``paper`` policy presets.

    python bench/bench_plan.py [--presets cpu,paper] [--particles 24] [--threads 1,2] [--reps 5] [--quick]

Tokens as for 3D-DLP-VC voxel particles: M particles of width F = 12, proprio 10, background z_bg 4,
actions 7, no language; horizon/exe of the ``stack`` task (16 / 8); batch 1 (one environment). The
normaliser keeps its identity statistics (timing does not depend on them). Per replan the policy executes
``exe`` actions, so the per-control-step planning cost is the replan latency / exe.
"""

from __future__ import annotations

import argparse

import common  # noqa: F401  (sys.path)
import torch
from common import add_timing_args, print_machine, record, set_threads, timeit, timing_choice

from dlp3d.policy.ec_diffuser.configuration_ec_diffuser import get_policy_preset
from dlp3d.policy.ec_diffuser.modeling_ec_diffuser import ECDiffuserPolicy


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="cpu,paper")
    ap.add_argument("--task", default="stack")
    ap.add_argument("--particles", type=int, default=24)
    add_timing_args(ap, "1 thread, 3 repetitions")
    a = ap.parse_args(argv)
    print_machine()
    threads, reps = timing_choice(a)
    recs = []
    for preset in a.presets.split(","):
        cfg, _ = get_policy_preset(preset, a.task)
        cfg = cfg.replace(particle_dim=12, bg_dim=4)
        torch.manual_seed(0)
        policy = ECDiffuserPolicy(cfg).eval()
        g = torch.Generator().manual_seed(0)
        obs = {
            "particles": torch.randn(1, a.particles, 12, generator=g),
            "proprio": torch.randn(1, cfg.proprio_dim, generator=g),
            "bg": torch.randn(1, cfg.bg_dim, generator=g),
        }
        nparam = sum(p.numel() for p in policy.denoiser.parameters())
        for thr in threads:
            set_threads(thr)
            t = timeit(lambda p=policy, o=obs, g=g: p.plan(o, generator=g), reps)
            recs.append(
                record(
                    "plan",
                    preset=preset,
                    particles=a.particles,
                    threads=thr,
                    horizon=cfg.horizon,
                    exe=cfg.n_exe_steps,
                    diffusion_steps=cfg.diffusion_steps,
                    params=nparam,
                    timing=t,
                )
            )
            print(
                f"plan {preset} (H {cfg.horizon}, exe {cfg.n_exe_steps}, T {cfg.diffusion_steps}, "
                f"{cfg.n_layers}x{cfg.hidden_dim}, {nparam / 1e6:.2f} M params) M {a.particles} {thr}t: "
                f"{t.fmt('ms')} per replan, CPU {t.cpu / cfg.n_exe_steps * 1e3:.1f} ms per control step",
                flush=True,
            )
    return recs


if __name__ == "__main__":
    main()
