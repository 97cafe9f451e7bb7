"""``dlp3d-eval data demos | frames | frame-view | mimicgen``: robot demonstrations and their voxel frames.

* ``demos``: scripted demonstrations of a task built here, in robomimic's HDF5 layout (the official MimicGen
  format), to ``<root>/mimicgen/<task>/demos.hdf5``.
* ``frames``: replay every demo's simulator states, render agentview + sideview RGB-D, fuse, crop to the
  task's workspace box and voxelise (RGBO) at each ``--resolution``; resumable (a killed run continues).
  ``--hdf5`` takes any robomimic/MimicGen file (e.g. an official ``stack_d0.hdf5``).
* ``frame-view``: render one live frame of a task and write a PNG (both cameras' RGB and depth, and the voxel
  grid as a 3D scatter) and a rerun recording (``.rrd``).
* ``mimicgen``: ``demos`` (if absent) then ``frames``, for the registered ``mimicgen`` datasets.
* ``refuse``: re-voxelise a stored extraction on another workspace box (a named ``--crop`` such as ``tight``,
  read by the datasets' ``crop`` option, or an explicit ``--box``); no simulator and no rendering.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from dlp3d.core.data.registry import data_root

__all__ = ["register"]

_TASK_HELP = (
    "task (scripted: stack, stack_three, square, nut_assembly, pick_place; or any of the 12 with --hdf5)"
)


def _root(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", default=None, help="data root (default: $DLP3D_DATA or ./data)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="hide progress bars")


def _frames_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--resolution",
        type=int,
        nargs="+",
        default=[64, 32],
        help="voxel grid resolutions (default: 64 32 = the paper's 64^3 and the cpu preset's 32^3)",
    )
    p.add_argument("--image-size", type=int, default=128, help="camera image size in pixels (default 128)")


def _run_demos(args: argparse.Namespace) -> int:
    from dlp3d.policy.data import demos_path
    from dlp3d.policy.demos import collect_demos

    out = Path(args.out) if args.out else demos_path(args.root, args.task)
    if out.exists() and not args.overwrite:
        print(f"{out} exists; pass --overwrite to re-record it")
        return 1
    s = collect_demos(args.task, args.n, out, seed=args.seed, noise=args.noise, progress=args.progress)
    print(json.dumps(s, indent=2))
    return 0


def _run_frames(args: argparse.Namespace) -> int:
    from dlp3d.policy.data import demos_path, frames_dir
    from dlp3d.policy.frames import extract_frames

    src = Path(args.hdf5) if args.hdf5 else demos_path(args.root, args.task)
    out = Path(args.out) if args.out else frames_dir(args.root, args.task)
    s = extract_frames(
        src,
        out,
        resolutions=args.resolution,
        image_size=args.image_size,
        max_demos=args.max_demos,
        overwrite=args.overwrite,
        progress=args.progress,
    )
    print(json.dumps(s, indent=2))
    return 0


def _run_refuse(args: argparse.Namespace) -> int:
    from dlp3d.policy.data import frames_dir, task_dir
    from dlp3d.policy.frames.refuse import crop_box, refuse_frames

    if (args.crop is None) == (args.box is None):
        raise SystemExit(
            "data refuse: give exactly one of --crop NAME or --box XMIN YMIN ZMIN XMAX YMAX ZMAX"
        )
    if args.crop is not None:
        pmin, pmax = crop_box(args.task, args.crop)
        default_out = task_dir(args.root, args.task) / f"frames-{args.crop}"
    else:
        pmin, pmax = args.box[:3], args.box[3:]
        if args.out is None:
            raise SystemExit("data refuse: --box needs --out (a named --crop has a default location)")
        default_out = None
    src = Path(args.src) if args.src else frames_dir(args.root, args.task)
    out = Path(args.out) if args.out else default_out
    s = refuse_frames(
        src, out, pmin, pmax, resolutions=args.resolution, progress=args.progress, workers=args.workers
    )
    print(json.dumps(s, indent=2))
    return 0


def _run_mimicgen(args: argparse.Namespace) -> int:
    from dlp3d.policy.data import generate_mimicgen

    s = generate_mimicgen(
        data_root(args.root),
        task=args.task,
        n=args.n,
        seed=args.seed,
        resolutions=args.resolution,
        capture_size=args.image_size,
        progress=args.progress,
    )
    print(json.dumps(s, indent=2))
    return 0


def write_frame_png(frame, path: str | os.PathLike, title: str, resolution: int) -> Path:
    """PNG: per camera RGB and depth, plus the voxel grid's occupied voxels as a coloured 3D scatter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from dlp3d.core.geometry import grid_to_points
    from dlp3d.core.io import atomic_write_bytes

    cams = list(frame.cameras.values())
    fig = plt.figure(figsize=(4.2 * (len(cams) + 1), 8))
    for i, c in enumerate(cams):
        ax = fig.add_subplot(2, len(cams) + 1, i + 1)
        ax.imshow(c.rgb)
        ax.set_title(f"{c.name} RGB")
        ax.axis("off")
        ax = fig.add_subplot(2, len(cams) + 1, len(cams) + 1 + i + 1)
        im = ax.imshow(c.depth, cmap="viridis")
        ax.set_title(f"{c.name} depth (m)")
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.046)
    g = frame.grids[resolution]
    pts = grid_to_points(g)
    ax = fig.add_subplot(1, len(cams) + 1, len(cams) + 1, projection="3d")
    ax.scatter(pts.points[:, 0], pts.points[:, 1], pts.points[:, 2], c=pts.colors, s=2, depthshade=False)
    ax.set_xlim(g.pmin[0], g.pmax[0])
    ax.set_ylim(g.pmin[1], g.pmax[1])
    ax.set_zlim(g.pmin[2], g.pmax[2])
    ax.set_box_aspect(tuple(np.asarray(g.pmax) - np.asarray(g.pmin)))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=30, azim=-150)
    ax.set_title(f"fused RGBO voxels {resolution}^3 ({g.n_occupied} occupied)")
    fig.suptitle(title)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def write_frame_rrd(frame, path: str | os.PathLike, resolution: int, name: str = "dlp3d-frame") -> Path:
    """rerun recording: camera images/depth with their pinhole models and poses, fused cloud, voxel grid."""
    import numpy as np
    import rerun as rr

    from dlp3d.core.geometry import grid_to_points

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    rec = rr.RecordingStream(name)
    rec.save(str(tmp))
    for c in frame.cameras.values():
        T = c.T_wc
        rec.log(f"world/cameras/{c.name}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        h, w = c.depth.shape
        rec.log(f"world/cameras/{c.name}/image", rr.Pinhole(image_from_camera=c.K, resolution=[w, h]))
        rec.log(f"world/cameras/{c.name}/image/rgb", rr.Image(c.rgb))
        rec.log(f"world/cameras/{c.name}/image/depth", rr.DepthImage(c.depth, meter=1.0))
    cl = frame.cloud
    rec.log("world/fused_cloud", rr.Points3D(cl.points, colors=cl.colors_uint8(), radii=0.002))
    g = frame.grids[resolution]
    pts = grid_to_points(g)
    half = np.asarray(g.voxel_size) / 2
    rec.log(
        f"world/voxels_{resolution}",
        rr.Boxes3D(
            centers=pts.points,
            half_sizes=np.tile(half, (len(pts), 1)),
            colors=(np.clip(pts.colors, 0, 1) * 255).astype(np.uint8),
            fill_mode="solid",
        ),
    )
    ctr = (np.asarray(g.pmin) + np.asarray(g.pmax)) / 2
    rec.log("world/workspace", rr.Boxes3D(centers=[ctr], half_sizes=[(np.asarray(g.pmax) - g.pmin) / 2]))
    rec.flush()
    del rec
    os.replace(tmp, path)
    return path


def _run_frame_view(args: argparse.Namespace) -> int:
    from dlp3d.policy.envs import make_env
    from dlp3d.policy.frames import frame_from_env

    out = Path(args.out) if args.out else data_root(args.root) / "mimicgen" / args.task / "view"
    t0 = time.perf_counter()
    env = make_env(args.task, seed=args.seed, render_cameras=True, image_size=args.image_size)
    fr = frame_from_env(env, [args.resolution])
    env.close()
    stem = f"{args.task}_seed{args.seed}_{args.resolution}"
    g = fr.grids[args.resolution]
    title = (
        f"{args.task} (seed {args.seed}): {fr.n_points} fused points, {fr.n_outside} outside the box, "
        f"{g.n_occupied} occupied voxels"
    )
    png = write_frame_png(fr, out / f"{stem}.png", title, args.resolution)
    rrd = write_frame_rrd(fr, out / f"{stem}.rrd", args.resolution)
    print(f"wrote {png} and {rrd} ({time.perf_counter() - t0:.1f} s)")
    return 0


def register(sub) -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    p = sub.add_parser(
        "demos", help="scripted demonstrations (robomimic HDF5)", description=__doc__, formatter_class=fmt
    )
    p.add_argument("--task", required=True, help=_TASK_HELP)
    p.add_argument("--n", type=int, default=200, help="successful demonstrations to record (default 200)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed; episode i uses seed + i")
    p.add_argument("--noise", type=float, default=0.0, help="std of Gaussian arm-action noise (default 0)")
    p.add_argument("--out", default=None, help="output file (default <root>/mimicgen/<task>/demos.hdf5)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    _root(p)
    p.set_defaults(_data_run=_run_demos)

    p = sub.add_parser(
        "frames",
        help="replay demos -> fused RGB-D -> voxel frames (resumable)",
        description=__doc__,
        formatter_class=fmt,
    )
    p.add_argument("--task", required=True, help=_TASK_HELP)
    p.add_argument("--hdf5", default=None, help="demonstrations (default <root>/mimicgen/<task>/demos.hdf5)")
    p.add_argument("--out", default=None, help="extraction directory (default <root>/mimicgen/<task>/frames)")
    p.add_argument("--max-demos", type=int, default=None, help="only the first N demos")
    p.add_argument("--overwrite", action="store_true", help="discard an extraction made with other settings")
    _frames_args(p)
    _root(p)
    p.set_defaults(_data_run=_run_frames)

    p = sub.add_parser(
        "frame-view",
        help="PNG + rerun recording of one fused, voxelised frame",
        description=__doc__,
        formatter_class=fmt,
    )
    p.add_argument("--task", required=True, help=_TASK_HELP)
    p.add_argument("--seed", type=int, default=0, help="episode seed of the initial state (default 0)")
    p.add_argument("--resolution", type=int, default=64, help="voxel grid resolution (default 64)")
    p.add_argument("--image-size", type=int, default=128, help="camera image size (default 128)")
    p.add_argument("--out", default=None, help="output folder (default <root>/mimicgen/<task>/view)")
    _root(p)
    p.set_defaults(_data_run=_run_frame_view)

    p = sub.add_parser(
        "refuse",
        help="re-voxelise stored frames on another workspace box (no rendering)",
        description=__doc__,
        formatter_class=fmt,
    )
    p.add_argument("--task", required=True, help=_TASK_HELP)
    p.add_argument(
        "--crop", default=None, help="a named box (e.g. tight); output <root>/mimicgen/<task>/frames-<crop>"
    )
    p.add_argument(
        "--box", type=float, nargs=6, default=None, metavar="V", help="XMIN YMIN ZMIN XMAX YMAX ZMAX (metres)"
    )
    p.add_argument("--src", default=None, help="source extraction (default <root>/mimicgen/<task>/frames)")
    p.add_argument("--out", default=None, help="output directory (required with --box)")
    p.add_argument(
        "--resolution", type=int, nargs="+", default=None, help="grid sizes (default: the source's)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="demo shards re-fused at once, one process each (default 1; the same output for any count)",
    )
    _root(p)
    p.set_defaults(_data_run=_run_refuse)

    p = sub.add_parser(
        "mimicgen",
        help="scripted demos + frames for the `mimicgen` datasets",
        description=__doc__,
        formatter_class=fmt,
    )
    p.add_argument("--task", required=True, help=_TASK_HELP)
    p.add_argument("--n", type=int, default=50, help="demonstrations if none are recorded yet (default 50)")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    _frames_args(p)
    _root(p)
    p.set_defaults(_data_run=_run_mimicgen)
