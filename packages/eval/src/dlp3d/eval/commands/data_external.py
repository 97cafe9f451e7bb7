"""``dlp3d-eval data rgbd-scenes-v2 | shapenet-scenes | robosuite-objects | rlbench``: external datasets.

Converters from the datasets' real on-disk formats into the dlp3d format (docs/DATA_FORMAT.md), written to
``<root>/<name>/`` (``<root>/rlbench/<task>/`` for RLBench); ``robosuite-objects`` needs no download (it
builds scenes from the meshes robosuite ships). Re-running with the same settings reuses what is there and
only adds missing resolutions; other settings need ``--overwrite``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from dlp3d.core.data.registry import data_root

__all__ = ["register"]


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--root",
        default=None,
        help="data root (default: $DLP3D_DATA or ./data); the dataset goes to <root>/<name>/",
    )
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
    p.add_argument(
        "--overwrite", action="store_true", help="replace an existing dataset made with different settings"
    )
    p.add_argument("--no-progress", dest="progress", action="store_false", help="hide the progress bars")


def _src(p: argparse.ArgumentParser, default: str, what: str) -> None:
    p.add_argument("--src", default=None, help=f"{what} (default: <root>/{default})")


def _report(path: Path, t0: float) -> int:
    from dlp3d.core.data.format import read_manifest

    m = read_manifest(path)
    dt = time.perf_counter() - t0
    print(f"wrote {path} ({m['count']} samples: {m['counts']}, {dt:.1f} s)")
    return 0


def _run_uw(args: argparse.Namespace) -> int:
    from dlp3d.core.data.external import uw_rgbd_scenes as uw

    root = data_root(args.root)
    src = Path(args.src) if args.src else root / "external" / "rgbd-scenes-v2"
    cfg = uw.UWScenesConfig(seed=args.seed, augmentations=args.augmentations, resolutions=args.resolution)
    t0 = time.perf_counter()
    out = uw.generate_rgbd_scenes_v2(
        root / uw.NAME, src, cfg, overwrite=args.overwrite, progress=args.progress
    )
    return _report(out, t0)


def _run_mesh(args: argparse.Namespace) -> int:
    from dlp3d.core.data.external import shapenet_scenes as sns

    root = data_root(args.root)
    if args._dataset == "shapenet-scenes":
        src = Path(args.src) if args.src else root / "external" / "ShapeNetCore.v2"
        lib = sns.shapenet_library(src, models_per_category=args.models_per_category, seed=args.seed)
    else:
        lib = sns.robosuite_library()
    cfg = sns.MeshScenesConfig(
        count=args.count,
        seed=args.seed,
        resolutions=args.resolution,
        n_objects_min=args.objects[0],
        n_objects_max=args.objects[1],
    )
    t0 = time.perf_counter()
    out = sns.generate_mesh_scenes(
        root / args._dataset, lib, cfg, name=args._dataset, overwrite=args.overwrite, progress=args.progress
    )
    return _report(out, t0)


def _run_rlbench(args: argparse.Namespace) -> int:
    from dlp3d.core.data.external import rlbench_demos as rb

    root = data_root(args.root)
    src = Path(args.src) if args.src else root / "external" / "rlbench"
    cfg = rb.RLBenchConfig(
        task=args.task, resolutions=args.resolution, max_episodes=args.max_episodes, stride=args.stride
    )
    t0 = time.perf_counter()
    out = rb.convert_rlbench(
        root / "rlbench" / args.task, src, cfg, overwrite=args.overwrite, progress=args.progress
    )
    return _report(out, t0)


def register(subparsers) -> None:
    """Adds the ``rgbd-scenes-v2``, ``shapenet-scenes``, ``robosuite-objects`` and ``rlbench`` subcommands."""
    from dlp3d.core.data.external import rlbench_demos as rb
    from dlp3d.core.data.external import uw_rgbd_scenes as uw

    p = subparsers.add_parser(
        "rgbd-scenes-v2",
        help="UW RGB-D Scenes v2 -> tabletop rearrangements (5 per scene) voxelised to RGB grids",
        description=(uw.__doc__ or "").split("\n\n")[0]
        + " Reads <src>/pc/NN.ply + NN.label; finds the table "
        "(RANSAC plane, canonical frame with the table normal +z), splits objects into 2 cm connected "
        "components, rearranges them collision-free on the table and voxelises each rearrangement on the "
        "scene's own box. Splits are by UW scene.",
    )
    _src(p, "external/rgbd-scenes-v2", "the UW folder holding pc/")
    _common(p)
    p.add_argument("--augmentations", type=int, default=5, help="rearrangements per scene (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of RANSAC and the rearrangements")
    p.set_defaults(_data_run=_run_uw)

    for name, helptext, desc in (
        (
            "shapenet-scenes",
            "ShapeNetScenes: ShapeNetCore v2 meshes on a table, voxelised",
            "2-5 ShapeNetCore v2 models (chair, table, mug, bottle, lamp; 70 per category) per scene, "
            "largest extent 8-22 cm, random yaw, non-overlapping on the 0.8 x 0.6 m table, area-uniform "
            "surface points coloured from the materials (Kd / map_Kd), 2 mm noise; PLY + RGB voxel grids.",
        ),
        (
            "robosuite-objects",
            "the same scenes built from the object meshes robosuite ships (no download)",
            "ShapeNetScenes' builder over robosuite's textured object meshes (bottle, bread, can, cereal, "
            "handles, lemon, milk). Labelled 'robosuite object meshes' in the manifest; not ShapeNet.",
        ),
    ):
        q = subparsers.add_parser(name, help=helptext, description=desc)
        if name == "shapenet-scenes":
            _src(q, "external/ShapeNetCore.v2", "the ShapeNetCore v2 directory (<synset>/<model>/models/)")
            q.add_argument(
                "--models-per-category", type=int, default=70, help="models drawn per category (default 70)"
            )
        _common(q)
        q.add_argument(
            "--count",
            "--n",
            dest="count",
            type=int,
            default=1000,
            help="number of scenes (default 1000; the paper uses about 40 000)",
        )
        q.add_argument(
            "--seed", type=int, default=0, help="generator seed; scene i uses the stream (seed, i)"
        )
        q.add_argument(
            "--objects",
            type=int,
            nargs=2,
            default=[2, 5],
            metavar=("MIN", "MAX"),
            help="objects per scene (default 2 5)",
        )
        q.set_defaults(_data_run=_run_mesh, _dataset=name)

    r = subparsers.add_parser(
        "rlbench",
        help="RLBench demo folders -> fused 4-camera RGB voxel frames + proprio/actions (no RLBench needed)",
        description="Reads <src>/<task>/variation*/episodes/episode*/ (low_dim_obs.pkl without importing "
        "RLBench, RGB PNGs, RGB-encoded depth PNGs decoded with each camera's near/far), back-projects and "
        f"fuses {', '.join(rb.CAMERAS)}, crops to the fixed box {rb.WORKSPACE_PMIN}..{rb.WORKSPACE_PMAX} m "
        "and voxelises every step; stores per-episode proprio [x, y, z, rot6d, gripper_open] and actions. "
        "Splits are by episode.",
    )
    _src(r, "external/rlbench", "the folder holding <task>/variation*/")
    r.add_argument("--task", required=True, help="RLBench task folder name (e.g. close_jar)")
    _common(r)
    r.add_argument("--max-episodes", type=int, default=0, help="convert at most this many episodes (0: all)")
    r.add_argument("--stride", type=int, default=1, help="keep every k-th step (default 1)")
    r.set_defaults(_data_run=_run_rlbench)
