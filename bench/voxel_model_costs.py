"""Costs of 3D-DLP-VC (the voxel particle model): K-means prior, training step (fp32 / bf16), peak
memory, encode.

    python bench/voxel_model_costs.py --res 64 --batch 2 --threads 2 [--steps 3] [--what
    prior,step,bf16,encode]

Prints one line per measurement (median of ``--steps`` repeats after one warm-up). Peak memory is the
process's
max RSS (``resource.getrusage``), so run one configuration per process for a clean figure.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import torch

from dlp3d.core.models.voxel.model import DLP3DVoxel
from dlp3d.core.models.voxel.presets import paper_model_config
from dlp3d.core.models.voxel.priors import kmeans_prior_rgb


def adam_step(model, batch: dict, opt, bf16: bool) -> None:
    """One training step: zero_grad + forward + loss (bf16 autocast if asked) + backward + optimiser step."""
    opt.zero_grad(set_to_none=True)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        out = model(batch)
        loss = model.loss(batch, out)["loss"]
    loss.backward()
    opt.step()


def scene(B: int, n: int, seed: int = 0) -> dict:
    """A GenericShapes-like scene: a table slab plus 6 coloured boxes (surface voxels only)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.zeros(B, 3, n, n, n)
    occ = torch.zeros(B, 1, n, n, n)
    t = max(1, n // 32)
    x[:, :, :t] = 0.6
    occ[:, :, :t] = 1
    for b in range(B):
        for _ in range(6):
            s = int(torch.randint(n // 10, n // 5, (1,), generator=g))
            c = torch.randint(0, n - s, (3,), generator=g)
            col = torch.rand(3, generator=g)
            z0, y0, x0 = t, int(c[1]), int(c[2])
            sl = (slice(z0, z0 + s), slice(y0, y0 + s), slice(x0, x0 + s))
            shell = torch.ones(s, s, s)
            shell[1:-1, 1:-1, 1:-1] = 0
            x[b, :, sl[0], sl[1], sl[2]] = torch.where(shell > 0, col[:, None, None, None], 0.0)
            occ[b, 0, sl[0], sl[1], sl[2]] = shell
    return {"x": x, "occ": occ}


def timeit(fn, reps: int) -> tuple[float, float]:
    """(median wall seconds, median process-CPU seconds) of ``fn`` over ``reps`` runs after one warm-up.

    On a shared machine the CPU time is the figure to compare: with T threads on an idle machine the wall
    time is about CPU / T (less for ops that do not parallelise)."""
    fn()
    ws, cs = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ws.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return statistics.median(ws), statistics.median(cs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--particles", type=int, default=24)
    ap.add_argument("--what", default="prior,step,bf16,encode")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    n = a.res
    what = set(a.what.split(","))
    cfg = paper_model_config("generic-shapes-rgb", "rgb")[0].replace(
        n_particles=a.particles, patch_size=16 if n >= 64 else 8
    )
    model = DLP3DVoxel(cfg, (n, n, n))
    nparam = sum(p.numel() for p in model.parameters())
    print(
        f"config: paper preset (GenericShapes row, stem stride {cfg.glimpse_stem_stride}) {n}^3 "
        f"batch {a.batch} K={cfg.n_proposals} M={cfg.n_particles} glimpse {model.g} "
        f"patch {cfg.patch_size} params {nparam / 1e6:.2f} M threads {a.threads}"
    )
    if "prior" in what:
        b4 = scene(4, n)
        t, c = timeit(lambda: kmeans_prior_rgb(b4["x"], b4["occ"], 64), a.steps)
        print(f"kmeans prior {n}^3 batch 4: wall {t * 1e3:.1f} ms, CPU {c * 1e3:.1f} ms")
    batch = scene(a.batch, n)
    opt = torch.optim.Adam(model.parameters(), lr=8e-5, eps=1e-6)

    def step(bf16: bool) -> None:
        adam_step(model, batch, opt, bf16)

    model.train()
    if "step" in what:
        t, c = timeit(lambda: step(False), a.steps)
        print(f"train step fp32: wall {t:.2f} s, CPU {c:.2f} s")
    if "bf16" in what:
        t, c = timeit(lambda: step(True), a.steps)
        print(f"train step bf16 autocast: wall {t:.2f} s, CPU {c:.2f} s")
    if "encode" in what:
        model.eval()
        x1 = batch["x"][:1]
        t, c = timeit(lambda: model.encode(x1), max(a.steps, 5))
        print(f"encode one frame fp32 (eval): wall {t * 1e3:.1f} ms, CPU {c * 1e3:.1f} ms")
        with torch.autocast("cpu", dtype=torch.bfloat16):
            t, c = timeit(lambda: model.encode(x1), max(a.steps, 5))
        print(f"encode one frame bf16 (eval): wall {t * 1e3:.1f} ms, CPU {c * 1e3:.1f} ms")
    print(f"peak RSS: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
