#!/usr/bin/env python
"""What FG-ARI (cubes + robot) can a decomposition reach that splits the robot into pieces?

On robot frames the robot is one instance label and most of the foreground (about 80 % of the voxels in the
tight crop, 86 % of the pixels in the RGB-D images), so FG-ARI over cubes + robot is set by how the robot is
split. This computes, on the test split's own labels, the FG-ARI of hand-made assignments:

* ``k pieces``: every object exactly one entity, the robot's voxels / pixels split into ``k`` compact pieces
  (K-means on their coordinates, 20 Lloyd iterations from ``k`` random members; the split a K-means prior
  over occupied voxels makes);
* ``largest f``: every object exactly one entity, one entity holds the fraction ``f`` of the robot (its
  elements with the smallest first coordinate, i.e. one end of the arm) and the rest is split in 5 pieces.

So a target on FG-ARI (cubes + robot) can be read as "the robot in at most k pieces". Frames without the
robot in view are skipped (there FG-ARI is the objects' alone). The robot label is the largest instance
label (MuJoCo frames: objects ``1..K``, robot ``K + 1``).

    .venv/bin/python scripts/fg_ari_ceiling.py --dataset mimicgen --option crop=tight --option resolution=32
    .venv/bin/python scripts/fg_ari_ceiling.py --dataset mimicgen-rgbd

Prints a JSON object: frames used, the robot's share of the foreground, and the mean FG-ARI of each
assignment.
"""

from __future__ import annotations

import argparse
import json


def split_pieces(coords, k: int, generator):
    """``coords [N, d]`` float → ``[N]`` int64 piece of each element: K-means with ``k`` centres."""
    import torch

    k = min(k, len(coords))
    centres = coords[torch.randperm(len(coords), generator=generator)[:k]]
    assign = torch.zeros(len(coords), dtype=torch.long)
    for _ in range(20):
        assign = torch.cdist(coords, centres).argmin(1)
        centres = torch.stack(
            [coords[assign == j].mean(0) if (assign == j).any() else centres[j] for j in range(k)]
        )
    return assign


def largest_piece(coords, frac: float, rest_pieces: int = 5):
    """``[N]`` piece of each element: piece 0 holds the ``frac`` of the elements with the smallest first
    coordinate, the remainder is cut into ``rest_pieces`` equal runs along that coordinate."""
    import torch

    n = len(coords)
    order = torch.argsort(coords[:, 0], stable=True)
    n_big = int(round(frac * n))
    assign = torch.empty(n, dtype=torch.long)
    assign[order[:n_big]] = 0
    rest = order[n_big:]
    assign[rest] = 1 + torch.arange(len(rest)) * rest_pieces // max(1, len(rest))
    return assign


def assignment_ari(labels, robot_label: int, robot_assign):
    """FG-ARI of: each object label its own entity, the robot's elements (row-major order) split by
    ``robot_assign``."""
    import torch

    from dlp3d.eval.metrics.ari import foreground_ari

    n_obj = robot_label - 1
    E = n_obj + int(robot_assign.max()) + 1
    masks = torch.zeros(1, E, labels.numel())
    flat = labels.flatten()
    for j in range(1, robot_label):
        masks[0, j - 1, flat == j] = 1.0
    robot_idx = torch.nonzero(flat == robot_label).squeeze(1)
    masks[0, n_obj + robot_assign, robot_idx] = 1.0
    return float(foreground_ari(masks.view(1, E, *labels.shape), labels[None])[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", required=True, help="a labelled robot-frame dataset, e.g. mimicgen")
    ap.add_argument("--option", action="append", default=[], help="load option KEY=VALUE (repeatable)")
    ap.add_argument("--data-root", default=None, help="data root (default: $DLP3D_DATA or ./data)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--frames", type=int, default=160, help="frames, evenly spaced over the split")
    ap.add_argument("--pieces", default="1,2,3,4,6,10", help="comma-separated k of the 'k pieces' rows")
    ap.add_argument("--largest", default="0.9,0.8,0.7,0.6", help="comma-separated f of the 'largest f' rows")
    ap.add_argument("--min-robot", type=int, default=10, help="skip frames with fewer robot elements")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    import numpy as np
    import torch

    from dlp3d.core.data.registry import data_root, load_dataset
    from dlp3d.eval.commands._protocol_args import _kv

    try:  # robot datasets are registered by the policy package
        import dlp3d.policy  # noqa: F401
    except ImportError:
        pass
    torch.set_num_threads(1)
    opts = _kv(a.option, "--option")  # the protocol commands' KEY=VALUE parsing (JSON values, else strings)
    ds = load_dataset(a.dataset, a.split, root=data_root(a.data_root), **opts)
    pieces = [int(k) for k in a.pieces.split(",") if k]
    largest = [float(f) for f in a.largest.split(",") if f]
    gen = torch.Generator().manual_seed(a.seed)
    rows: dict[str, list[float]] = {f"{k} pieces": [] for k in pieces}
    rows.update({f"largest {f}": [] for f in largest})
    share = []
    for i in np.linspace(0, len(ds) - 1, min(a.frames, len(ds))).astype(int):
        labels = torch.as_tensor(ds[int(i)]["labels"]).long()
        robot_label = int(labels.max())
        if robot_label < 2:
            continue
        robot = labels == robot_label
        if int(robot.sum()) < a.min_robot:
            continue
        share.append(float(robot.sum()) / float((labels >= 1).sum()))
        coords = torch.nonzero(robot).float()
        for k in pieces:
            rows[f"{k} pieces"].append(assignment_ari(labels, robot_label, split_pieces(coords, k, gen)))
        for f in largest:
            rows[f"largest {f}"].append(assignment_ari(labels, robot_label, largest_piece(coords, f)))
    if not share:
        raise SystemExit(f"no {a.split} frame of {a.dataset} has the robot in view (label max >= 2)")
    report = {
        "dataset": a.dataset,
        "options": opts,
        "split": a.split,
        "frames": len(share),
        "robot_share_of_foreground": round(float(np.mean(share)), 4),
        "fg_ari": {name: round(float(np.mean(v)), 4) for name, v in rows.items()},
    }
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
