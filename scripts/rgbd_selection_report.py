#!/usr/bin/env python
"""Where does an image particle model (3D-DLP-D / 2D-DLP) put its particles? A diagnostic for the
particle-selection failure described in docs/EVALUATION.md (3D-DLP-D).

    .venv/bin/python scripts/rgbd_selection_report.py RUN_OR_CHECKPOINT [--scenes 48] [--data-root data]

On the first N test scenes of the run's dataset (eval mode, deterministic selection) it reports, for the prior
patches that hold an object pixel / only table pixels / only empty space (instance labels): the fraction
selected, the median selection uncertainty u = Σ(SSM variance + offset variance) and its mean rank among the
K proposals (0 = most certain); the share of objects whose pixels are > 50 % inside some selected box; the
active particles per scene (z_t > 0.5); the median box side; and the test metrics of those scenes.
"""

from __future__ import annotations

import argparse
import json

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", help="run folder or checkpoint of a 3d-dlp-d / 2d-dlp model")
    ap.add_argument("--scenes", type=int, default=48, help="first N test scenes (default 48)")
    ap.add_argument("--data-root", default=None, help="data root (default: the run's data.root)")
    args = ap.parse_args()

    from torch.utils.data import DataLoader, Subset

    from dlp3d.core.data.registry import load_dataset
    from dlp3d.core.models.image.stn2d import box_masks
    from dlp3d.core.train import load_trained
    from dlp3d.eval.metrics.compute import compute_metrics

    torch.set_num_threads(1)
    model, rc = load_trained(args.checkpoint)
    model.eval()
    root = args.data_root or rc.data.root
    ds = load_dataset(rc.data.dataset, "test", root=root, **rc.data.load_options())
    n = min(args.scenes, len(ds))
    b = next(iter(DataLoader(Subset(ds, range(n)), batch_size=n)))
    with torch.no_grad():
        x = model._input(b["x"])
        enc = model._encode(x)
    lab = b["labels"].reshape(n, *x.shape[-2:])
    hh, ww = lab.shape[-2:]
    p = model.cfg.patch_size
    lp = lab.reshape(n, hh // p, p, ww // p, p).permute(0, 1, 3, 2, 4).reshape(n, -1, p * p)
    kinds = {"object": (lp >= 1).any(-1)}
    kinds["table"] = (lp == 0).any(-1) & ~kinds["object"]
    kinds["empty"] = ~kinds["object"] & ~kinds["table"]
    sel = torch.zeros(lp.shape[:2], dtype=torch.bool)
    sel.scatter_(1, enc["selected"], True)
    u = enc["proposal_var"].sum(-1) + enc["proposal_offset_logvar"].exp().sum(-1)
    rank = u.argsort(1).argsort(1).float()
    report: dict = {"checkpoint": str(args.checkpoint), "scenes": n, "patches": {}}
    for name, m in kinds.items():
        report["patches"][name] = {
            "share_of_patches": round(float(m.float().mean()), 3),
            "selected": round(float(sel[m].float().mean()), 3),
            "median_u": round(float(u[m].median()), 4),
            "mean_rank": round(float(rank[m].mean()), 1),
        }
    boxes = box_masks(enc["z_p"], enc["z_s"], hh, ww)  # [B, M, H, W]
    hit = tot = 0
    for i in range(n):
        for obj in range(1, int(lab[i].max()) + 1):
            pix = lab[i] == obj
            if pix.any():
                tot += 1
                hit += int((boxes[i][:, pix].mean(-1) > 0.5).any())
    report["objects_inside_a_selected_box"] = round(hit / max(tot, 1), 3)
    report["active_particles_per_scene"] = round(float((enc["z_t"] > 0.5).float().sum(1).mean()), 1)
    report["median_box_side_of_image"] = round(float(enc["z_s"].median()), 3)
    acc: dict = {}
    with torch.no_grad():
        for i in range(0, n, 8):
            bb = {k: v[i : i + 8] for k, v in b.items() if torch.is_tensor(v)}
            for k, v in compute_metrics(bb, model.reconstruct(bb), "rgbd").items():
                acc.setdefault(k, []).append(v)
    report["metrics"] = {k: round(float(torch.cat(v).nanmean()), 4) for k, v in acc.items()}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
