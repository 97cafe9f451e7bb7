"""``dlp3d-eval probe``: the token probe of a frozen representation on a task's frames (no rollouts)."""

from __future__ import annotations

import argparse
import json
import sys

HELP = "token probe: how well a frozen representation's tokens locate the task's objects (no rollouts)"

DESCRIPTION = """Token probe (dlp3d.policy.probe) of one frozen representation on a frame extraction.

The representation encodes the frames of the training split's demos and of the held-out demos (val + test
splits by default) on the box it was trained on (read from its checkpoint's run config; frames fused onto
another box are refused). Reported per object on the held-out demos: the distance from the true position
(the demos' stored simulator states) to the nearest active particle, and the position RMSE / yaw error of a
small attention probe fitted on the training demos' tokens. Prints the report as JSON (and writes it with
--out), and exits 3 when the worst position RMSE is above --max-error (the policy protocol's gate).

examples:
  dlp3d-eval probe --representation 3d-dlp=runs/recon-cpu/checkpoints/mimicgen/3d-dlp-vc/486e3ee6ef51 \\
      --frames data/mimicgen/stack/frames-tight --stride 4"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--representation", required=True, metavar="METHOD=PATH", help="e.g. 3d-dlp=RUN")
    parser.add_argument(
        "--frames",
        required=True,
        help="frame extraction directory (on the representation's box); its demos file gives the states",
    )
    parser.add_argument("--demos", help="demonstrations HDF5 (default: the one the frames' manifest names)")
    parser.add_argument("--heldout", default="val,test", help="held-out splits, comma separated (val,test)")
    parser.add_argument("--stride", type=int, default=1, help="every k-th frame of each demo (default 1)")
    parser.add_argument("--steps", type=int, default=None, help="probe fit steps (default ProbeConfig)")
    parser.add_argument("--max-error", type=float, default=None, help="gate in metres (default 0.02)")
    parser.add_argument("--out", help="write the report JSON here too")
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    import os

    import torch

    from dlp3d.policy.frames.store import FrameStore
    from dlp3d.policy.probe import PROBE_MAX_ERROR_M, ProbeConfig, run_probe, true_object_poses
    from dlp3d.policy.tokens_dataset import Representation, build_token_episodes

    method, sep, path = args.representation.partition("=")
    if not sep:
        print(
            f"dlp3d-eval probe: --representation {args.representation!r}: expected METHOD=PATH",
            file=sys.stderr,
        )
        return 2
    n_threads = int(os.environ.get("DLP3D_THREADS", "0") or 0)
    if n_threads > 0:
        torch.set_num_threads(n_threads)
    store = FrameStore(args.frames)
    train = store.split("train")
    held = [d for s in args.heldout.split(",") if s for d in store.split(s)]
    rep = Representation.load(method, path, resolution=0, cameras=tuple(store.cameras), device="cpu")
    demos = args.demos or store.manifest["source"]["file"]
    prog = not args.no_progress
    toks = {
        d: e["particles"].numpy()
        for d, e in zip(
            train + held,
            build_token_episodes(rep, store, demos=train + held, progress=prog, stride=args.stride),
        )
    }
    poses, ks = true_object_poses(demos, train + held)
    poses = dict(zip(train + held, [p[:: args.stride] for p in poses]))
    cfg = ProbeConfig() if args.steps is None else ProbeConfig(steps=args.steps)
    report = run_probe(
        [toks[d] for d in train],
        [poses[d] for d in train],
        [toks[d] for d in held],
        [poses[d] for d in held],
        ks,
        method,
        rep.workspace,
        cfg,
    )
    max_error = PROBE_MAX_ERROR_M if args.max_error is None else args.max_error
    report.update(
        representation=str(path),
        frames=str(store.root),
        demos=str(demos),
        stride=args.stride,
        heldout_splits=args.heldout,
        threshold_m=max_error,
    )
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        from dlp3d.core.io import atomic_write_json

        atomic_write_json(args.out, report)
    if max_error > 0 and report["max_position_rmse_m"] > max_error:
        print(
            f"dlp3d-eval probe: worst held-out position RMSE {report['max_position_rmse_m']:.4f} m > "
            f"{max_error:g} m",
            file=sys.stderr,
        )
        return 3
    return 0
