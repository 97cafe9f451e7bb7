"""``dlp3d-eval data generic-shapes | generic-shapes-rgbd | 2d-generic-shapes``: seeded synthetic datasets.

Datasets go to ``<root>/<name>/`` (root: ``--root``, else ``$DLP3D_DATA``, else ``./data``); the on-disk
format is described in docs/DATA_FORMAT.md. Re-running with the same seed and count reuses what is there
(the voxel command only adds the missing resolutions); a different configuration needs ``--overwrite``.
"""

from __future__ import annotations

import argparse
import time

from dlp3d.core.data.registry import data_root

__all__ = ["register"]


def _common(p: argparse.ArgumentParser, default_count: int) -> None:
    p.add_argument(
        "--count",
        "--n",
        dest="count",
        type=int,
        default=default_count,
        help=f"number of scenes (default {default_count}; the paper uses about 40 000)",
    )
    p.add_argument("--seed", type=int, default=0, help="generator seed; scene i uses the stream (seed, i)")
    p.add_argument(
        "--root",
        default=None,
        help="data root (default: $DLP3D_DATA or ./data); the dataset goes to <root>/<name>/",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing dataset made with a different configuration",
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="generate scenes in this many processes (same files; default 1)",
    )


def _report(path, t0: float, count: int) -> int:
    dt = time.perf_counter() - t0
    print(f"wrote {path} ({count} scenes, {dt:.1f} s, {dt / max(count, 1) * 1e3:.0f} ms/scene)")
    return 0


def _run_voxels(args: argparse.Namespace) -> int:
    from dlp3d.core.data.synthetic.register import generate_voxels

    t0 = time.perf_counter()
    path = generate_voxels(
        data_root(args.root),
        count=args.count,
        seed=args.seed,
        resolutions=args.resolution,
        overwrite=args.overwrite,
        progress=args.progress,
        workers=args.workers,
    )
    return _report(path, t0, args.count)


def _run_rgbd(args: argparse.Namespace) -> int:
    from dlp3d.core.data.registry import get_dataset_spec

    spec = get_dataset_spec(args._dataset)
    t0 = time.perf_counter()
    path = spec.generate(
        data_root(args.root),
        count=args.count,
        seed=args.seed,
        image_size=args.image_size,
        n_views=args.views,
        camera_distance=args.camera_distance,
        camera_elevation=args.camera_elevation,
        overwrite=args.overwrite,
        progress=args.progress,
        workers=args.workers,
    )
    return _report(path, t0, args.count)


VOXEL_DESC = (
    "GenericShapes point-cloud scenes: 3-7 primitives (cube, sphere, cylinder, cone, capsule; 4-12 cm, "
    "anisotropic scale 0.8-1.3, random yaw, random colours) on a 0.8 x 0.6 m table of a random colour, "
    "2000-6000 surface points each, 2 mm noise; written as coloured, labelled PLY and voxelised (mean RGB, "
    "occupancy, majority-vote instance labels) on the fixed box (-0.41, -0.31, -0.01)..(0.41, 0.31, 0.19) m. "
    "The datasets generic-shapes-rgb and generic-shapes-occ both read these files."
)
RGBD_DESC = {
    "generic-shapes-rgbd": (
        "GenericShapes scenes rendered with MuJoCo to RGB-D images with per-pixel instance masks. Cameras "
        "sit on a circle around the table (elevation 50 deg, 1 m away); K and camera-to-world T_wc "
        "(OpenCV axes) are stored with every sample."
    ),
    "2d-generic-shapes": (
        "Flat 2D shapes (disc, ellipse, square, rectangle, triangle, hexagon) placed in 3D above a table at "
        "random heights, rendered with MuJoCo to RGB-D with instance masks (steep camera, elevation 75 deg)."
    ),
}

RGBD_HELP = {
    "generic-shapes-rgbd": "GenericShapes scenes rendered to RGB-D with instance masks (MuJoCo)",
    "2d-generic-shapes": "flat 2D shapes placed in 3D, rendered to RGB-D with instance masks (MuJoCo)",
}


def register(subparsers) -> None:
    """Adds the ``generic-shapes``, ``generic-shapes-rgbd`` and ``2d-generic-shapes`` data subcommands."""
    p = subparsers.add_parser(
        "generic-shapes",
        aliases=["generic-shapes-rgb", "generic-shapes-occ"],
        help="coloured primitive point-cloud scenes (PLY) voxelised to RGB/occupancy grids",
        description=VOXEL_DESC,
    )
    _common(p, 1000)
    p.add_argument(
        "--resolution",
        "--resolutions",
        dest="resolution",
        type=int,
        nargs="+",
        default=[64],
        metavar="N",
        help="voxel grid sizes N (N^3), e.g. --resolution 32 64 (default 64)",
    )
    p.set_defaults(_data_run=_run_voxels)

    for name, desc in RGBD_DESC.items():
        q = subparsers.add_parser(name, help=RGBD_HELP[name], description=desc)
        _common(q, 1000)
        q.add_argument("--image-size", type=int, default=64, help="square image side in pixels (default 64)")
        q.add_argument("--views", type=int, default=1, help="cameras per scene (default 1)")
        q.add_argument(
            "--camera-distance",
            type=float,
            default=None,
            metavar="M",
            help="camera distance to the table centre in m (default: the dataset's, 0.62 for "
            "generic-shapes-rgbd, 0.6 for 2d-generic-shapes); closer framing makes the objects larger",
        )
        q.add_argument(
            "--camera-elevation",
            type=float,
            default=None,
            metavar="DEG",
            help="camera elevation above the table plane in degrees (default: the dataset's)",
        )
        q.set_defaults(_data_run=_run_rgbd, _dataset=name)
