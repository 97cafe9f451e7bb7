"""β sweep of the VAE baseline through the project's own training command.

    python -m dlp3d.baselines.sweep --dataset generic-shapes-rgb --betas 1e-3 1e-2 1e-1 1 \
        --preset cpu --steps 200 --set data.resolution=16 --out runs/vae-beta-sweep

For every β this runs ``dlp3d-eval train --model vae --dataset D --preset P --set model.beta=β ...`` (a
subprocess: checkpoints, resume and provenance are the trainer's), then loads the final checkpoint with
:func:`dlp3d.core.train.load_trained` and scores ``reconstruct()`` on the validation split:

* voxels — masked PSNR (MSE over ground-truth-occupied voxels × channels, peak 1, per sample, then the mean;
  RGB only) and IoU (prediction occupied where ‖RGB‖₂ > 0.1 for RGB voxels — the authors' rule — or where the
  occupancy probability > 0.5; ground truth = ``occ``; two empty grids count as IoU 1);
* RGB-D — PSNR over all pixels and channels (peak 1), per sample, then the mean.

These are the sweep's selection scores (the protocol's official metrics live in ``dlp3d.eval``). The pick
is the β with the best validation score (masked PSNR, else IoU, else PSNR). ``sweep.json`` (atomic) records
the commands, configs, seed, git revision and results.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader, default_collate

from dlp3d.core.io import atomic_write_json

__all__ = ["score_reconstructions", "main"]


def _psnr(mse: torch.Tensor) -> torch.Tensor:
    return -10.0 * torch.log10(mse.clamp_min(1e-10))


@torch.no_grad()
def score_reconstructions(model, loader, device: str = "cpu") -> dict[str, float]:
    """Mean validation scores of ``model.reconstruct`` over ``loader`` (see the module docstring)."""
    sums: dict[str, float] = {}
    n = 0
    for batch in loader:
        batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
        recon = model.reconstruct(batch).recon.float()
        x = batch["x"].float()
        b = x.shape[0]
        scores: dict[str, torch.Tensor] = {}
        if "occ" in batch and x.ndim == 5:
            occ = batch["occ"].float()
            if x.shape[1] == 3:
                err = ((recon - x) ** 2 * occ).flatten(1).sum(1) / (3 * occ.flatten(1).sum(1)).clamp_min(1)
                scores["masked_psnr"] = _psnr(err)
                pred = recon.norm(dim=1, keepdim=True) > 0.1
            else:
                pred = recon > 0.5
            gt = occ > 0.5
            inter = (pred & gt).flatten(1).sum(1).float()
            union = (pred | gt).flatten(1).sum(1).float()
            scores["iou"] = torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))
        else:
            scores["psnr"] = _psnr(((recon - x) ** 2).flatten(1).mean(1))
        for k, v in scores.items():
            sums[k] = sums.get(k, 0.0) + float(v.sum())
        n += b
    return {k: v / max(n, 1) for k, v in sums.items()}


def _train_command(args: argparse.Namespace, beta: float, out: Path) -> list[str]:
    exe = shutil.which("dlp3d-eval")
    cmd = [exe] if exe else [sys.executable, "-m", "dlp3d.eval.cli"]
    cmd += [
        "train",
        "--model",
        "vae",
        "--dataset",
        args.dataset,
        "--preset",
        args.preset,
        "--out",
        str(out),
        "--set",
        f"model.beta={beta}",
        "--set",
        f"train.seed={args.seed}",
        "--no-progress",
    ]
    if args.steps:
        cmd += ["--steps", str(args.steps)]
    for item in args.set or []:
        cmd += ["--set", item]
    return cmd


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m dlp3d.baselines.sweep",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--dataset", required=True, help="dataset name (e.g. generic-shapes-rgb)")
    p.add_argument("--betas", type=float, nargs="+", required=True, help="β values to train")
    p.add_argument("--preset", default="cpu", help="base preset (smoke | cpu | paper)")
    p.add_argument("--steps", type=int, default=0, help="train.steps override (0 = the preset's)")
    p.add_argument("--seed", type=int, default=0, help="train.seed of every run")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="further overrides for every run")
    p.add_argument("--val-split", default="val", help="split the runs are scored on")
    p.add_argument("--out", required=True, help="sweep folder: one run folder per β plus sweep.json")
    args = p.parse_args(argv)

    from dlp3d.core.data.registry import load_dataset
    from dlp3d.core.train.checkpoint import git_revision
    from dlp3d.core.train.trainer import load_trained

    out = Path(args.out)
    rows = []
    for beta in args.betas:
        run_dir = out / f"beta_{beta:g}"
        cmd = _train_command(args, beta, run_dir)
        print("$", " ".join(cmd), file=sys.stderr, flush=True)
        t0 = time.time()
        subprocess.run(cmd, check=True)
        wall = time.time() - t0
        model, run_cfg = load_trained(run_dir)
        ds = load_dataset(
            run_cfg.data.dataset, args.val_split, root=run_cfg.data.root, **run_cfg.data.load_options()
        )
        loader = DataLoader(ds, batch_size=8, shuffle=False, collate_fn=default_collate)
        scores = score_reconstructions(model, loader)
        rows.append(
            {
                "beta": beta,
                "command": cmd,
                "wall_s": round(wall, 1),
                "run_dir": str(run_dir),
                "run_config": run_cfg.to_dict(),
                "val": scores,
                "val_samples": len(ds),
            }
        )
        print(json.dumps({"beta": beta, **scores, "wall_s": round(wall, 1)}), file=sys.stderr, flush=True)
    key = next(k for k in ("masked_psnr", "iou", "psnr") if k in rows[0]["val"])
    best = max(rows, key=lambda r: r["val"][key] if math.isfinite(r["val"][key]) else -math.inf)
    summary = {
        "dataset": args.dataset,
        "preset": args.preset,
        "seed": args.seed,
        "git_revision": git_revision(),
        "selection": f"max val {key}",
        "best_beta": best["beta"],
        "runs": rows,
        "torch": torch.__version__,
    }
    atomic_write_json(out / "sweep.json", summary)
    print(f"| β | {' | '.join(rows[0]['val'])} | wall s |")
    print("|---|" + "---|" * (len(rows[0]["val"]) + 1))
    for r in rows:
        print(
            f"| {r['beta']:g} | " + " | ".join(f"{v:.4f}" for v in r["val"].values()) + f" | {r['wall_s']} |"
        )
    print(f"best β = {best['beta']:g} ({summary['selection']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
