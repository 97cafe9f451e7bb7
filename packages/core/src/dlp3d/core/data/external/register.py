"""Registers the external datasets (importing this module is enough; :mod:`dlp3d.core.data.zoo` does it).

========================  =======  ========  ==============================  =================================
name                      kind     channels  converted dataset (data root)   raw files the user provides
========================  =======  ========  ==============================  =================================
``rgbd-scenes-v2``        voxels   3         ``rgbd-scenes-v2/``             ``external/rgbd-scenes-v2/pc/``
``shapenet-scenes``       voxels   3         ``shapenet-scenes/``            ``external/ShapeNetCore.v2/``
``shapenet-scenes-occ``   voxels   1         ``shapenet-scenes/`` (same)     ``external/ShapeNetCore.v2/``
``robosuite-objects``     voxels   3         ``robosuite-objects/``          none: robosuite's shipped meshes
``rlbench``               voxels   3         ``rlbench/<task>/``             ``external/rlbench/<task>/``
========================  =======  ========  ==============================  =================================

A dataset is *available* when its converted directory is there or its raw files are: ``load`` converts the
raw files on first use with the default configuration (``dlp3d-eval data <name> --src DIR`` converts with
other settings). Load options: ``resolution`` (default 64; a missing one is added from the stored clouds
unless ``generate_missing=False``), ``verify``; ``rlbench`` also ``task`` (optional when a single task is
present). ``robosuite-objects`` is generated locally (``generate``: ``count``, ``seed``, ``resolution(s)``,
``overwrite``, ``progress``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..families import GENERIC_SHAPES, RGBD_SD_V2, SHAPENET_SCENES
from ..format import MANIFEST_NAME
from ..readers import MissingResolutionError, VoxelDataset
from ..registry import DatasetSpec, DatasetUnavailableError, register_dataset
from . import rlbench_demos as rb
from . import shapenet_scenes as sns
from . import uw_rgbd_scenes as uw
from ._clouds import add_cloud_resolutions

__all__ = ["RAW_DIRS", "generate_robosuite_objects", "rlbench_tasks"]

RAW_DIRS = {
    "rgbd-scenes-v2": "external/rgbd-scenes-v2",
    "shapenet-scenes": "external/ShapeNetCore.v2",
    "rlbench": "external/rlbench",
}
INSTRUCTIONS = {
    "rgbd-scenes-v2": (
        "put UW RGB-D Scenes v2 (rgbd-scenes-v2_pc.zip from http://rgbd-dataset.cs.washington.edu/dataset/"
        "rgbd-scenes-v2/) at <root>/external/rgbd-scenes-v2/pc/NN.ply and NN.label, then `dlp3d-eval data "
        "rgbd-scenes-v2 --src <root>/external/rgbd-scenes-v2` (or just load it: it converts on first use)"
    ),
    "shapenet-scenes": (
        "put ShapeNetCore v2 (https://shapenet.org) at <root>/external/ShapeNetCore.v2/<synset>/<model>/"
        "models/model_normalized.obj (+ .mtl) with the synsets 03001627 chair, 04379243 table, 03797390 mug, "
        "02876657 "
        "bottle, 03636649 lamp, then `dlp3d-eval data shapenet-scenes --src <root>/external/ShapeNetCore.v2`"
    ),
    "rlbench": (
        "put RLBench demos (RLBench's dataset_generator.py output, e.g. PerAct's) at <root>/external/rlbench/"
        "<task>/variation<N>/episodes/episode<M>/ (low_dim_obs.pkl, {front,overhead,left_shoulder,"
        "right_shoulder}_{rgb,depth}/<i>.png), then `dlp3d-eval data rlbench --src <root>/external/rlbench "
        "--task <task>`"
    ),
    "robosuite-objects": "generated locally from robosuite's meshes: `dlp3d-eval data robosuite-objects`",
}


def _converted(root: Path, sub: str) -> bool:
    return (Path(root) / sub / MANIFEST_NAME).exists()


def _open(d: Path, split: str, resolution: int, channels: str, verify: bool, generate_missing: bool, add):
    try:
        return VoxelDataset(d, split, resolution=resolution, channels=channels, verify=verify)
    except MissingResolutionError:
        if not generate_missing:
            raise
        add(d, int(resolution))
        return VoxelDataset(d, split, resolution=resolution, channels=channels, verify=verify)


def _add_clouds(d: Path, res: int) -> None:
    add_cloud_resolutions(d, [res])


# ----------------------------------------------------------------------------------------------- UW
def _uw_available(root: Path) -> bool:
    raw = Path(root) / RAW_DIRS["rgbd-scenes-v2"] / "pc"
    return _converted(root, uw.NAME) or (raw.is_dir() and any(raw.glob("*.label")))


def _uw_load(root, split, *, resolution: int = 64, generate_missing: bool = True, verify: bool = True):
    d = Path(root) / uw.NAME
    if not _converted(root, uw.NAME):
        uw.generate_rgbd_scenes_v2(
            d, Path(root) / RAW_DIRS["rgbd-scenes-v2"], uw.UWScenesConfig(resolutions=[int(resolution)])
        )
    return _open(d, split, resolution, "rgb", verify, generate_missing, _add_clouds)


# ----------------------------------------------------------------------------------------------- ShapeNet
def _sn_available(root: Path) -> bool:
    raw = Path(root) / RAW_DIRS["shapenet-scenes"]
    return _converted(root, "shapenet-scenes") or all((raw / s).is_dir() for s in sns.SHAPENET_CATEGORIES)


def _sn_load(channels: str):
    def load(root, split, *, resolution: int = 64, generate_missing: bool = True, verify: bool = True):
        d = Path(root) / "shapenet-scenes"
        if not _converted(root, "shapenet-scenes"):
            lib = sns.shapenet_library(Path(root) / RAW_DIRS["shapenet-scenes"])
            cfg = sns.MeshScenesConfig(resolutions=[int(resolution)])
            sns.generate_mesh_scenes(d, lib, cfg, name="shapenet-scenes")
        return _open(d, split, resolution, channels, verify, generate_missing, _add_clouds)

    return load


# ----------------------------------------------------------------------------------------------- robosuite
def generate_robosuite_objects(
    root: str | Path,
    *,
    count: int = 1000,
    seed: int = 0,
    resolution: int | None = None,
    resolutions: Sequence[int] | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Builds ``<root>/robosuite-objects`` from the object meshes robosuite ships (no ShapeNet needed)."""
    if resolution is not None and resolutions is not None:
        raise TypeError("pass either resolution or resolutions, not both")
    res = [int(r) for r in resolutions] if resolutions is not None else [int(resolution or 64)]
    cfg = sns.MeshScenesConfig(count=count, seed=seed, resolutions=res)
    return sns.generate_mesh_scenes(
        Path(root) / "robosuite-objects",
        sns.robosuite_library(),
        cfg,
        name="robosuite-objects",
        overwrite=overwrite,
        progress=progress,
    )


def _ro_load(root, split, *, resolution: int = 64, generate_missing: bool = True, verify: bool = True):
    return _open(
        Path(root) / "robosuite-objects", split, resolution, "rgb", verify, generate_missing, _add_clouds
    )


# ----------------------------------------------------------------------------------------------- RLBench
def rlbench_tasks(root: str | Path) -> dict[str, str]:
    """Tasks present under the data root: ``{task: "converted" | "raw"}``."""
    out: dict[str, str] = {}
    raw = Path(root) / RAW_DIRS["rlbench"]
    if raw.is_dir():
        out.update({p.name: "raw" for p in raw.iterdir() if p.is_dir() and any(p.glob("variation*"))})
    conv = Path(root) / "rlbench"
    if conv.is_dir():
        out.update({p.name: "converted" for p in conv.iterdir() if (p / MANIFEST_NAME).exists()})
    return out


def _rl_available(root: Path) -> bool:
    return bool(rlbench_tasks(root))


def _rl_load(
    root,
    split,
    *,
    task: str | None = None,
    resolution: int = 64,
    generate_missing: bool = True,
    verify: bool = True,
):
    tasks = rlbench_tasks(root)
    if task is None:
        if len(tasks) != 1:
            raise ValueError(f"rlbench: pass task=<name> (present: {sorted(tasks) or 'none'})")
        task = next(iter(tasks))
    if task not in tasks:
        raise DatasetUnavailableError(f"rlbench task {task!r} not under {root}: {INSTRUCTIONS['rlbench']}")
    d = Path(root) / "rlbench" / task
    src = Path(root) / RAW_DIRS["rlbench"]

    def add(d: Path, res: int) -> None:
        from ..format import read_manifest

        gen = read_manifest(d)["generator"]
        cfg = rb.RLBenchConfig.from_dict(
            {k: v for k, v in gen.items() if k in rb.RLBenchConfig.__dataclass_fields__}
        )
        cfg.resolutions = [res]
        rb.convert_rlbench(d, gen["src"], cfg)

    if not _converted(d.parent, task):
        rb.convert_rlbench(d, src, rb.RLBenchConfig(task=task, resolutions=[int(resolution)]))
    return _open(d, split, resolution, "rgb", verify, generate_missing, add)


# ----------------------------------------------------------------------------------------------- registry
register_dataset(
    DatasetSpec(
        name="rgbd-scenes-v2",
        kind="voxels",
        channels=3,
        load=_uw_load,
        is_available=_uw_available,
        instructions=INSTRUCTIONS["rgbd-scenes-v2"],
        summary="UW RGB-D Scenes v2 tabletops, 5 collision-free rearrangements per scene, RGB voxels",
        tags=("external", "real", "voxels", "rgb", "paper:RGB-D-SD-v2"),
        family=RGBD_SD_V2,
    )
)
register_dataset(
    DatasetSpec(
        name="shapenet-scenes",
        kind="voxels",
        channels=3,
        load=_sn_load("rgb"),
        is_available=_sn_available,
        instructions=INSTRUCTIONS["shapenet-scenes"],
        summary="ShapeNetScenes: 2-5 ShapeNetCore v2 models (5 categories) on a table, RGB voxels",
        tags=("external", "voxels", "rgb", "paper:ShapeNetScenes"),
        family=SHAPENET_SCENES,
    )
)
register_dataset(
    DatasetSpec(
        name="shapenet-scenes-occ",
        kind="voxels",
        channels=1,
        load=_sn_load("occ"),
        is_available=_sn_available,
        instructions=INSTRUCTIONS["shapenet-scenes"],
        summary="ShapeNetScenes occupancy voxels (same files as shapenet-scenes)",
        tags=("external", "voxels", "occupancy", "paper:ShapeNetScenes"),
        family=SHAPENET_SCENES,
    )
)
register_dataset(
    DatasetSpec(
        name="robosuite-objects",
        kind="voxels",
        channels=3,
        load=_ro_load,
        is_available=lambda root: _converted(root, "robosuite-objects"),
        generate=generate_robosuite_objects,
        instructions=INSTRUCTIONS["robosuite-objects"],
        summary="2-5 of robosuite's textured object meshes on a table (not ShapeNet)",
        tags=("synthetic", "voxels", "rgb", "paper:robosuite-objects (not in the paper)"),
        family=SHAPENET_SCENES,  # real-mesh object scenes on the GenericShapes table, like ShapeNetScenes
    )
)
register_dataset(
    DatasetSpec(
        name="rlbench",
        kind="voxels",
        channels=3,
        load=_rl_load,
        is_available=_rl_available,
        instructions=INSTRUCTIONS["rlbench"],
        summary="RLBench demos: front/overhead/shoulder RGB-D fused into RGB voxels on the fixed box",
        tags=("external", "robot", "voxels", "rgb", "paper:RLBench"),
        family=GENERIC_SHAPES,
    )
)
