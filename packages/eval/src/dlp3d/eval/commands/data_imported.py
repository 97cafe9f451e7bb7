"""``dlp3d-eval data ply | rgbd``: your own scenes (PLY clouds, or RGB-D frames with cameras) as a dataset.

The dataset goes to ``<root>/<name>/`` in the project's format (docs/DATA_FORMAT.md, "Your own scenes") and
is then usable by name: ``dlp3d-eval train --dataset NAME``, ``recon --dataset NAME``, ``view``, ``edit``. Bad
input stops the import with a message naming the file; NaN/inf points and points outside the box are
dropped, counted per scene in the manifest and reported here.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dlp3d.core.data.registry import data_root

__all__ = ["register"]


def _common(p: argparse.ArgumentParser, box_required: bool) -> None:
    p.add_argument("--src", required=True, help="the folder holding your files")
    p.add_argument("--name", required=True, help="dataset name (the directory <root>/<name>/ and --dataset)")
    p.add_argument(
        "--box",
        type=float,
        nargs=6,
        required=box_required,
        default=None,
        metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
        help="voxel box in world coordinates (metres); points outside are dropped and counted",
    )
    p.add_argument(
        "--resolution",
        "--resolutions",
        dest="resolution",
        type=int,
        nargs="+",
        default=[64],
        metavar="N",
        help="voxel grid sizes N (N^3), e.g. --resolution 16 32 64 (default 64; others are added on load)",
    )
    p.add_argument(
        "--root", default=None, help="data root (default: $DLP3D_DATA or ./data); writes <root>/<name>/"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace a dataset of that name made from other files"
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bar")


def _report(path: Path, t0: float, name: str) -> int:
    from dlp3d.core.data.format import read_manifest

    m = read_manifest(path)
    scenes = m.get("imported", {}).get("scenes", [])
    for s in scenes:
        dropped = []
        if s.get("n_nonfinite"):
            dropped.append(f"{s['n_nonfinite']} NaN/inf points")
        if s.get("n_outside"):
            dropped.append(f"{s['n_outside']} points outside the box")
        if dropped:
            print(f"{', '.join(s['sources'])}: dropped {', '.join(dropped)}")
        if s.get("n_invalid_pixels"):
            n = s["n_invalid_pixels"]
            print(f"{', '.join(s['sources'])}: {n} pixels without valid depth (0, NaN or inf)")
    unlabelled = [s for s in scenes if s.get("labels") == "none"]
    if unlabelled:
        print(
            f"{len(unlabelled)} of {len(scenes)} scenes have no labels (all 0): FG-ARI is meaningless there"
        )
    dt = time.perf_counter() - t0
    print(f"wrote {path} ({m['count']} scenes: {m['counts']}, {dt:.1f} s)")
    model = (
        "3d-dlp-d"
        if m["kind"] == "rgbd"
        else ("3d-dlp-v" if m.get("imported", {}).get("channels") == "occ" else "3d-dlp-vc")
    )
    print(f"use it by name: dlp3d-eval train --model {model} --dataset {name} --preset cpu --out runs/{name}")
    return 0


def _fail(what: str, e: Exception) -> int:
    print(f"dlp3d-eval data {what}: {e}", file=sys.stderr)
    return 1


def _run_ply(args: argparse.Namespace) -> int:
    from dlp3d.core.data.imported.ply_folder import PlyImportConfig, import_ply_folder
    from dlp3d.core.data.synthetic.common import DatasetExistsError
    from dlp3d.core.io import CorruptFileError

    cfg = PlyImportConfig(
        box=list(args.box),
        resolutions=args.resolution,
        channels=args.channels,
        label_property=args.label_property,
    )
    t0 = time.perf_counter()
    try:
        out = import_ply_folder(
            data_root(args.root), args.name, args.src, cfg, overwrite=args.overwrite, progress=args.progress
        )
    except (ValueError, FileNotFoundError, CorruptFileError, DatasetExistsError) as e:
        return _fail("ply", e)
    return _report(out, t0, args.name)


def _run_rgbd(args: argparse.Namespace) -> int:
    from dlp3d.core.data.imported.rgbd_frames import RGBDImportConfig, import_rgbd_frames
    from dlp3d.core.data.synthetic.common import DatasetExistsError
    from dlp3d.core.io import CorruptFileError

    cfg = RGBDImportConfig(
        box=list(args.box or []), resolutions=args.resolution, near=args.near, far=args.far
    )
    t0 = time.perf_counter()
    try:
        out = import_rgbd_frames(
            data_root(args.root), args.name, args.src, cfg, overwrite=args.overwrite, progress=args.progress
        )
    except (ValueError, FileNotFoundError, CorruptFileError, DatasetExistsError) as e:
        return _fail("rgbd", e)
    return _report(out, t0, args.name)


def register(subparsers) -> None:
    """Adds the ``ply`` and ``rgbd`` subcommands."""
    from dlp3d.core.data.imported import ply_folder, rgbd_frames

    p = subparsers.add_parser(
        "ply",
        help="your own scenes: a folder of coloured PLY point clouds -> a voxel dataset usable by name",
        description=ply_folder.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _common(p, box_required=True)
    p.add_argument(
        "--channels",
        choices=("rgb", "occ"),
        default="rgb",
        help="rgb: colours required, x = mean RGB per voxel (3d-dlp-vc); occ: occupancy only (3d-dlp-v)",
    )
    p.add_argument(
        "--label-property", default="label", help="per-point label property in the PLY (default label)"
    )
    p.set_defaults(_data_run=_run_ply)

    r = subparsers.add_parser(
        "rgbd",
        help="your own scenes: RGB-D frames + intrinsics + poses (a JSON per frame) -> RGB-D or voxels",
        description=rgbd_frames.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _common(r, box_required=False)
    r.add_argument(
        "--near", type=float, default=None, help="depth normalisation near plane (m; default: data's)"
    )
    r.add_argument(
        "--far", type=float, default=None, help="depth normalisation far plane (m; default: data's)"
    )
    r.set_defaults(_data_run=_run_rgbd)
