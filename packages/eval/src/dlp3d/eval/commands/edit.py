"""``dlp3d-eval edit``: latent editing of a trained particle model (move / scale / remove one particle)."""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

HELP = "latent editing: move/scale/remove a particle and write the before/after scene"

DESCRIPTION = """Encode one sample of a trained particle model's dataset, edit one particle, decode both.

Writes to --out (default: <checkpoint>/edits/sample<N>_particle<I>_<edit>/; for a
pretrained:<method>/<dataset> checkpoint runs/edits/<method>/<dataset>/sample<N>_particle<I>_<edit>/, never
inside pretrained/):
  edit.npz      before/after reconstructions [C, D, H, W], per-particle masks [M, D, H, W], the particles
                (z_p, z_s, z_t, z_f, z_bg) before and after, and the input x / occ
  before.ply    coloured points of the decoded scene before the edit (voxel models; world coordinates of
  after.ply     the dataset's workspace box; occupied = predicted occupancy: ‖RGB‖₂ > 0.1 for RGB voxels,
                p > 0.5 for occupancy voxels)
  edit.png      top views: input, the edited particle's voxels before / after, the voxels that changed
  edit.rrd      rerun recording of both scenes and the moved keypoint (if rerun-sdk is installed)
  edit.json     what was done (checkpoint, sample, particle, edit, particle position/scale before and after)
Positions are normalised coordinates in [-1, 1] ordered (x, y, z); --move adds (dx, dy, dz) to z_p; --scale
multiplies the particle's box side; --remove sets its transparency z_t to 0. Use --list to print the
particles of the sample (index, position, scale, transparency) and pick one."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--checkpoint",
        required=True,
        help="a training run folder, one of its checkpoints/step_* folders, or pretrained:<method>/<dataset>",
    )
    p.add_argument(
        "--data-root", help="data root of the sample (default: the run config's, else $DLP3D_DATA or ./data)"
    )
    p.add_argument("--sample", type=int, default=0, help="sample index in the split (default 0)")
    p.add_argument("--split", default="test", help="dataset split (default: test)")
    p.add_argument("--particle", type=int, help="index of the particle to edit (see --list)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--move", type=float, nargs="+", metavar="D", help="translation dx dy [dz] (normalised units)"
    )
    g.add_argument("--scale", type=float, help="multiply the particle's box side by this factor")
    g.add_argument("--remove", action="store_true", help="switch the particle off (z_t = 0)")
    p.add_argument("--list", action="store_true", help="print the sample's particles and exit")
    p.add_argument("--out", default=None, help="output folder")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--no-rerun", action="store_true", help="do not write the rerun recording")


def _np(t):
    return t.detach().float().cpu().numpy()


def _ply(path: Path, recon, pmin, pmax) -> int:
    import numpy as np

    from dlp3d.core.geometry.ply import write_ply
    from dlp3d.core.geometry.voxel import grid_to_points

    r = _np(recon)
    occ = (r[0] > 0.5) if r.shape[0] == 1 else (np.linalg.norm(r, axis=0) > 0.1)
    grid = r if r.shape[0] == 3 else np.repeat(r, 3, axis=0)
    cloud = grid_to_points(grid, pmin, pmax, occupancy=occ.astype(np.float32))
    write_ply(path, cloud)
    return len(cloud)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from dlp3d.core.data.registry import DatasetUnavailableError, load_dataset
    from dlp3d.core.edit import move_particle, remove_particle, scale_particle
    from dlp3d.core.io import CorruptFileError, atomic_write_bytes, atomic_write_json
    from dlp3d.core.pretrained import PREFIX, is_pretrained_name
    from dlp3d.core.train import load_trained

    try:
        model, run_cfg = load_trained(args.checkpoint, device=args.device)
    except (FileNotFoundError, CorruptFileError) as e:
        print(f"dlp3d-eval edit: {e}", file=sys.stderr)
        return 1
    if not hasattr(model, "encode") or not hasattr(model, "decode"):
        print(
            f"dlp3d-eval edit: model {run_cfg.model_name!r} is not a particle model (no encode/decode)",
            file=sys.stderr,
        )
        return 2
    try:
        ds = load_dataset(
            run_cfg.data.dataset,
            args.split,
            root=args.data_root or run_cfg.data.root,
            **run_cfg.data.load_options(),
        )
    except (DatasetUnavailableError, KeyError) as e:
        print(f"dlp3d-eval edit: {e} (or pass --data-root)", file=sys.stderr)
        return 1
    if not 0 <= args.sample < len(ds):
        print(
            f"dlp3d-eval edit: --sample {args.sample} out of range; "
            f"split {args.split!r} has {len(ds)} samples",
            file=sys.stderr,
        )
        return 2
    item = ds[args.sample]
    x = item["x"].unsqueeze(0).to(args.device)
    occ = item["occ"].unsqueeze(0).to(args.device) if "occ" in item else None
    model.eval()
    with torch.no_grad():
        p0 = model.encode(x, occ) if occ is not None and x.dim() == 5 else model.encode(x)
    M = p0.n_particles
    if args.list or args.particle is None:
        print(f"{'i':>3} {'z_t':>6}  position (x, y[, z])          box side (fraction of grid)")
        for i in range(M):
            pos = ", ".join(f"{v:+.3f}" for v in p0.z_p[0, i].tolist())
            sc = ", ".join(f"{v:.3f}" for v in p0.scale[0, i].tolist())
            print(f"{i:>3} {p0.z_t[0, i].item():6.3f}  ({pos})   ({sc})")
        if args.particle is None and not args.list:
            print("dlp3d-eval edit: pass --particle I and one of --move/--scale/--remove", file=sys.stderr)
            return 2
        return 0
    if not 0 <= args.particle < M:
        print(
            f"dlp3d-eval edit: --particle {args.particle} out of range (the model has {M} particles)",
            file=sys.stderr,
        )
        return 2
    if args.move is not None:
        p1, what = (
            move_particle(p0, args.particle, args.move),
            "move_" + "_".join(f"{v:+g}" for v in args.move),
        )
    elif args.scale is not None:
        p1, what = scale_particle(p0, args.particle, args.scale), f"scale_{args.scale:g}"
    elif args.remove:
        p1, what = remove_particle(p0, args.particle), "remove"
    else:
        print("dlp3d-eval edit: choose one of --move, --scale, --remove", file=sys.stderr)
        return 2
    with torch.no_grad():
        d0, d1 = model.decode(p0), model.decode(p1)
    base = (
        Path("runs", "edits", str(args.checkpoint)[len(PREFIX) :])
        if is_pretrained_name(args.checkpoint)
        else Path(args.checkpoint) / "edits"
    )
    out = Path(args.out) if args.out else base / f"sample{args.sample}_particle{args.particle}_{what}"
    out.mkdir(parents=True, exist_ok=True)
    arrays = {
        "x": _np(x[0]),
        "recon_before": _np(d0["recon"][0]),
        "recon_after": _np(d1["recon"][0]),
        "masks_before": _np(d0["masks"][0]),
        "masks_after": _np(d1["masks"][0]),
    }
    if occ is not None:
        arrays["occ"] = _np(occ[0])
    for tag, pp in (("before", p0), ("after", p1)):
        for f in ("z_p", "z_s", "z_t", "z_f", "z_bg"):
            arrays[f"{f}_{tag}"] = _np(getattr(pp, f)[0])
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(out / "edit.npz", buf.getvalue())
    written = ["edit.npz"]
    if x.dim() == 5 and hasattr(ds, "pmin"):
        n0 = _ply(out / "before.ply", d0["recon"][0], ds.pmin, ds.pmax)
        n1 = _ply(out / "after.ply", d1["recon"][0], ds.pmin, ds.pmax)
        written += [f"before.ply ({n0} points)", f"after.ply ({n1} points)"]
        from dlp3d.eval.viz.figures import edit_figure

        edit_figure(
            out / "edit.png",
            arrays["x"],
            arrays["recon_before"],
            arrays["recon_after"],
            arrays["masks_before"][args.particle],
            arrays["masks_after"][args.particle],
            occ=arrays.get("occ"),
            title=f"{run_cfg.model_name} / {args.split} #{args.sample}: particle {args.particle} {what}",
        )
        written.append("edit.png")
    if not args.no_rerun:
        try:
            from dlp3d.core.models.base import ReconOutput
            from dlp3d.eval.viz.rerun import log_edit

            def ro(d, pp):
                return ReconOutput(
                    recon=d["recon"],
                    entity_masks=d["masks"],
                    bg_mask=d["bg_mask"],
                    keypoints=pp.z_p,
                    scales=2 * pp.scale,
                    presence=pp.z_t,
                )

            batch = {"x": x, **({"occ": occ} if occ is not None else {})}
            kind = "voxels" if x.dim() == 5 else "rgbd"
            log_edit(out / "edit.rrd", batch, ro(d0, p0), ro(d1, p1), kind=kind, edited=[args.particle])
            written.append("edit.rrd")
        except ModuleNotFoundError as e:
            print(f"dlp3d-eval edit: no rerun recording ({e}); install rerun-sdk==0.23.1", file=sys.stderr)
    i = args.particle
    info = {
        "checkpoint": str(args.checkpoint),
        "model": run_cfg.model_name,
        "dataset": run_cfg.data.dataset,
        "split": args.split,
        "sample": args.sample,
        "particle": i,
        "edit": what,
        "z_p_before": p0.z_p[0, i].tolist(),
        "z_p_after": p1.z_p[0, i].tolist(),
        "scale_before": p0.scale[0, i].tolist(),
        "scale_after": p1.scale[0, i].tolist(),
        "z_t_before": float(p0.z_t[0, i]),
        "z_t_after": float(p1.z_t[0, i]),
        "changed_voxels": int(((d0["recon"] - d1["recon"]).abs().amax(1) > 0.05).sum()),
    }
    atomic_write_json(out / "edit.json", info)
    print(json.dumps(info, indent=1))
    print(f"wrote {out}: " + ", ".join(written + ["edit.json"]))
    return 0
