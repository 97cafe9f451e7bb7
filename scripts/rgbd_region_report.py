#!/usr/bin/env python
"""Which part of an image particle model (3D-DLP-D / 2D-DLP) draws each region of a robot scene, and how well?
A diagnostic for the reconstruction gap in docs/results/2026-12-21-rgbd-limits.md.

    .venv/bin/python scripts/rgbd_region_report.py RUN_OR_CHECKPOINT [--frames 32] [--data-root data]

On N test frames spread over the test split (eval mode) it prints, as JSON, per region (``background``:
label 0, the table and the rest of the static scene; ``robot``: the robot's label; ``objects``: every other
instance): the colour PSNR of the composite reconstruction, the colour PSNR of the background decoder's
image alone (what the scene would look like with every particle switched off), the mean background mask
there, the pixels per frame, and the region's share of the composite's squared colour error (the shares sum
to 1 over the regions; where the error is).
"""

from __future__ import annotations

import argparse
import json
import math

import torch


def _psnr(err: float, n: float) -> float:
    return 10.0 * math.log10(n / err) if err > 0 else 100.0


def region_report(model, batches, robot_label: int | None) -> dict:
    """Per-region numbers (module docstring) over ``batches`` (collated dicts with ``x [B, C, H, W]`` and
    ``labels [B, H, W]``) of an image particle model in eval mode."""
    from dlp3d.eval.metrics.compute import scene_regions

    acc: dict[str, dict[str, float]] = {}
    frames = 0
    with torch.no_grad():
        for b in batches:
            if "labels" not in b:
                raise ValueError("rgbd_region_report: the dataset has no instance labels")
            out = model(b)
            x = model._input(b["x"])[:, :3].float()
            lab = b["labels"].reshape(x.shape[0], 1, *x.shape[-2:])
            rec, bg = out["recon"][:, :3].clamp(0, 1).float(), out["bg"][:, :3].float()
            for r, m in scene_regions(lab, robot_label).items():
                w = m.float()
                a = acc.setdefault(r, {"err": 0.0, "err_bg": 0.0, "n": 0.0, "bg_mask": 0.0})
                a["err"] += float(((rec - x) ** 2 * w).sum())
                a["err_bg"] += float(((bg - x) ** 2 * w).sum())
                a["n"] += float(w.sum()) * 3
                a["bg_mask"] += float((out["bg_mask"].float() * w).sum())
            frames += x.shape[0]
    total = sum(a["err"] for a in acc.values())
    rep: dict = {"frames": frames, "regions": {}}
    for r, a in acc.items():
        if a["n"] == 0:
            continue
        rep["regions"][r] = {
            "psnr": round(_psnr(a["err"], a["n"]), 2),
            "psnr_background_decoder_alone": round(_psnr(a["err_bg"], a["n"]), 2),
            "bg_mask_mean": round(3 * a["bg_mask"] / a["n"], 3),
            "pixels_per_frame": round(a["n"] / 3 / frames, 1),
            "error_share": round(a["err"] / total, 3) if total > 0 else 0.0,
        }
    return rep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", help="run folder or checkpoint of a 3d-dlp-d / 2d-dlp model")
    ap.add_argument("--frames", type=int, default=32, help="test frames, evenly spaced (default 32)")
    ap.add_argument("--data-root", default=None, help="data root (default: the run's data.root)")
    ap.add_argument("--batch", type=int, default=16, help="frames per forward pass (default 16)")
    args = ap.parse_args()

    from torch.utils.data._utils.collate import default_collate

    from dlp3d.core.data.registry import load_dataset
    from dlp3d.core.train import load_trained

    try:  # robot datasets (mimicgen-rgbd) are registered by the policy package
        import dlp3d.policy  # noqa: F401
    except ModuleNotFoundError:
        pass

    torch.set_num_threads(1)
    model, rc = load_trained(args.checkpoint)
    model.eval()
    ds = load_dataset(rc.data.dataset, "test", root=args.data_root or rc.data.root, **rc.data.load_options())
    n = min(args.frames, len(ds))
    idx = [int(i * len(ds) / n) for i in range(n)]
    batches = (default_collate([ds[i] for i in idx[s : s + args.batch]]) for s in range(0, n, args.batch))
    rep = region_report(model, batches, getattr(ds, "robot_label", None))
    print(json.dumps({"checkpoint": str(args.checkpoint), "dataset": rc.data.dataset, **rep}, indent=1))


if __name__ == "__main__":
    main()
