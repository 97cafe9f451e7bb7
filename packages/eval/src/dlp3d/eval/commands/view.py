"""``dlp3d-eval view``: a rerun recording (.rrd) and PNG figures of one sample's decomposition."""

from __future__ import annotations

import argparse
import sys

HELP = "write a rerun recording (.rrd) and PNG figures of a decomposition"

DESCRIPTION = """Write a rerun recording (.rrd) of a trained model's decomposition of one dataset sample.

Voxel models: input voxels as coloured points, the reconstruction, each particle's voxels as its own entity
in its own colour (the voxels whose largest mask share is that particle), its keypoint and bounding box (from
z_s), and the background. RGB-D models: image, depth, their reconstructions, each particle's pixels, entity
masks, keypoints and boxes. --samples N puts N consecutive samples (from --sample) on the time line
`sample`; the file's default blueprint shows input | reconstruction | particles | background side by side.
Also writes <out>_decomposition.png (input, reconstruction, voxels coloured by owning particle, per-particle
masks, keypoints) for people without rerun. Open the recording with `rerun X.rrd` (or pass --open).

examples:
  dlp3d-eval view --checkpoint runs/quickstart/checkpoints/generic-shapes-rgb/3d-dlp-vc/<hash> --sample 0 \\
      --out scene0.rrd
  dlp3d-eval view --checkpoint runs/vc-cpu --split val --sample 3 --samples 8 --out val3.rrd --open"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--checkpoint",
        required=True,
        help="checkpoint directory, run folder (newest valid) or pretrained:<method>/<dataset>",
    )
    parser.add_argument("--sample", type=int, default=0, help="sample index in the split (default 0)")
    parser.add_argument(
        "--samples", type=int, default=1, help="samples on the time line, from --sample on (default 1)"
    )
    parser.add_argument("--split", default="test", help="dataset split (default: test)")
    parser.add_argument("--out", required=True, help="output .rrd path")
    parser.add_argument(
        "--data-root", help="data root (default: the run config's, else $DLP3D_DATA or ./data)"
    )
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument("--no-png", action="store_true", help="do not write the PNG figure")
    parser.add_argument(
        "--verify",
        action="store_true",
        help="check the file with `rerun rrd verify` and list its entity paths",
    )
    parser.add_argument(
        "--open",
        action="store_true",
        help="start the rerun viewer on the file where a display exists (else print the command)",
    )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import torch
    from torch.utils.data._utils.collate import default_collate

    from dlp3d.core.data.registry import DatasetUnavailableError, get_dataset_spec, load_dataset
    from dlp3d.core.io import CorruptFileError
    from dlp3d.core.train import load_trained

    from ..protocols.runner import import_plugins
    from ..viz.figures import save_figures
    from ..viz.rerun import has_display, record_decomposition, rerun_command, verify_recording

    import_plugins(())
    try:
        model, cfg = load_trained(args.checkpoint, device=args.device)
    except (FileNotFoundError, CorruptFileError) as e:
        print(f"dlp3d-eval view: {e}", file=sys.stderr)
        return 1
    spec = get_dataset_spec(cfg.data.dataset)
    try:
        ds = load_dataset(
            cfg.data.dataset, args.split, root=args.data_root or cfg.data.root, **cfg.data.load_options()
        )
    except (DatasetUnavailableError, KeyError) as e:
        from dlp3d.core.pretrained import is_pretrained_name

        hint = (
            f"; or make fresh scenes with `dlp3d-eval pretrained eval {args.checkpoint}` and pass "
            "--data-root <the fresh data folder it prints>"
            if is_pretrained_name(args.checkpoint)
            else ""
        )
        print(f"dlp3d-eval view: {e}{hint}", file=sys.stderr)
        return 1
    if not 0 <= args.sample < len(ds):
        print(
            f"dlp3d-eval view: --sample {args.sample} is out of range: split {args.split!r} of "
            f"{cfg.data.dataset!r} has {len(ds)} samples",
            file=sys.stderr,
        )
        return 2
    if args.samples < 1:
        print(f"dlp3d-eval view: --samples must be >= 1, got {args.samples}", file=sys.stderr)
        return 2
    idx = list(range(args.sample, min(args.sample + args.samples, len(ds))))
    batch = default_collate([ds[i] for i in idx])
    batch["index"] = torch.tensor(idx)  # the time line shows the split's own sample numbers
    batch = {k: v.to(args.device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
    with torch.no_grad():
        out = model.reconstruct(batch)
    path = record_decomposition(
        args.out,
        batch,
        out,
        kind=spec.kind,
        name=f"{cfg.data.dataset}/{cfg.model_name}/{args.split}{args.sample}",
    )
    print(f"wrote {path} ({len(idx)} sample(s) on the time line 'sample')")
    if not args.no_png:
        p = save_figures(
            Path(args.out).with_suffix(""),
            batch,
            out,
            kind=spec.kind,
            sample=0,
            title=f"{cfg.data.dataset} / {cfg.model_name} / {args.split} #{args.sample}",
        )[0]
        print(f"wrote {p}")
    if args.verify:
        for e in sorted(verify_recording(path)):
            print(f"  {e}")
    cmd = rerun_command(path)
    if args.open and has_display():
        import shlex
        import subprocess

        subprocess.Popen(shlex.split(cmd), start_new_session=True, stdin=subprocess.DEVNULL)
        print(f"started the viewer: {cmd}")
    elif args.open:
        print(f"no display here (DISPLAY/WAYLAND_DISPLAY unset): open it where there is one with\n  {cmd}")
    else:
        print(f"open it with: {cmd}")
    return 0
