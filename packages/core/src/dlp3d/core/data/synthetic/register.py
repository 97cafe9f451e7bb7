"""Registers the synthetic datasets (importing this module is enough; :mod:`dlp3d.core.data.zoo` does it).

==========================  =======  ========  =====================================================
name                        kind     channels  directory under the data root
==========================  =======  ========  =====================================================
``generic-shapes-rgb``      voxels   3         ``generic-shapes/`` (x = mean RGB per voxel)
``generic-shapes-occ``      voxels   1         ``generic-shapes/`` (x = occupancy; same files)
``generic-shapes-rgbd``     rgbd     4         ``generic-shapes-rgbd/``
``2d-generic-shapes``       rgbd     4         ``2d-generic-shapes/``
==========================  =======  ========  =====================================================

Options. Voxel ``load``: ``resolution`` (default 64), ``generate_missing`` (default True: a resolution that is
not on disk yet is added by re-voxelising the stored PLY files; False raises
:class:`~dlp3d.core.data.readers.MissingResolutionError` saying how to add it), ``verify``. Voxel
``generate``: ``count``, ``seed``, ``resolution`` or ``resolutions``, ``overwrite``, ``progress``,
``workers``.
RGB-D ``load``: ``views`` ("all", "each", an int or a list), ``resolution`` (expected image side; a
mismatch raises MissingResolutionError), ``verify``. RGB-D ``generate``: ``count``, ``seed``, ``image_size``
(default: ``resolution`` if given, else 64), ``n_views``, ``camera_distance`` / ``camera_elevation`` (m /
degrees; default: the dataset's camera), ``overwrite``, ``progress``, ``workers``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..families import GENERIC_SHAPES
from ..format import MANIFEST_NAME
from ..readers import MissingResolutionError, RGBDDataset, VoxelDataset
from ..registry import DatasetSpec, register_dataset
from . import generic_shapes as gs
from . import generic_shapes_rgbd as gsr
from . import shapes2d as s2d

__all__ = ["VOXEL_DIR", "RGBD_DIR", "SHAPES2D_DIR"]

VOXEL_DIR = gs.NAME  # "generic-shapes"
RGBD_DIR = gsr.NAME  # "generic-shapes-rgbd"
SHAPES2D_DIR = s2d.NAME  # "2d-generic-shapes"
DEFAULT_COUNT = 1000


def _available(sub: str):
    return lambda root: (Path(root) / sub / MANIFEST_NAME).exists()


def _resolutions(resolution: int | None, resolutions: Sequence[int] | None) -> list[int]:
    if resolution is not None and resolutions is not None:
        raise TypeError("pass either resolution or resolutions, not both")
    if resolutions is not None:
        return [int(r) for r in resolutions]
    return [int(resolution)] if resolution is not None else [64]


def generate_voxels(
    root: str | Path,
    *,
    count: int = DEFAULT_COUNT,
    seed: int = 0,
    resolution: int | None = None,
    resolutions: Sequence[int] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> Path:
    """Generates ``<root>/generic-shapes`` (PLY + voxel grids); an existing identical dataset only gets the
    missing resolutions."""
    cfg = gs.GenericShapesConfig(count=count, seed=seed, resolutions=_resolutions(resolution, resolutions))
    return gs.generate_generic_shapes(
        Path(root) / VOXEL_DIR, cfg, overwrite=overwrite, progress=progress, workers=workers
    )


def _load_voxels(channels: str):
    def load(
        root: str | Path,
        split: str,
        *,
        resolution: int = 64,
        generate_missing: bool = True,
        verify: bool = True,
    ) -> VoxelDataset:
        d = Path(root) / VOXEL_DIR
        try:
            return VoxelDataset(d, split, resolution=resolution, channels=channels, verify=verify)
        except MissingResolutionError:
            if not generate_missing:
                raise
            gs.add_resolutions(d, [int(resolution)])
            return VoxelDataset(d, split, resolution=resolution, channels=channels, verify=verify)

    return load


def _generate_rgbd(kind: str):
    def generate(
        root: str | Path,
        *,
        count: int = DEFAULT_COUNT,
        seed: int = 0,
        image_size: int | None = None,
        resolution: int | None = None,
        n_views: int = 1,
        camera_distance: float | None = None,
        camera_elevation: float | None = None,
        overwrite: bool = False,
        progress: bool = True,
        workers: int = 1,
    ) -> Path:
        image_size = int(image_size or resolution or 64)  # image_size wins: protocols pass both keys

        def set_camera(cam) -> None:
            cam.image_size, cam.n_views = int(image_size), int(n_views)
            if camera_distance is not None:
                cam.distance = float(camera_distance)
            if camera_elevation is not None:
                cam.elevation = float(camera_elevation)
            cam.validate()

        if kind == "generic":
            cfg = gsr.GenericShapesRGBDConfig(count=count, seed=seed)
            set_camera(cfg.camera)
            return gsr.generate_generic_shapes_rgbd(
                Path(root) / RGBD_DIR, cfg, overwrite=overwrite, progress=progress, workers=workers
            )
        cfg2 = s2d.Shapes2DConfig(count=count, seed=seed)
        set_camera(cfg2.camera)
        return s2d.generate_2d_generic_shapes(
            Path(root) / SHAPES2D_DIR, cfg2, overwrite=overwrite, progress=progress, workers=workers
        )

    return generate


def _load_rgbd(sub: str):
    def load(
        root: str | Path,
        split: str,
        *,
        views: Any = "all",
        resolution: int | None = None,
        verify: bool = True,
    ) -> RGBDDataset:
        return RGBDDataset(Path(root) / sub, split, views=views, resolution=resolution, verify=verify)

    return load


_VOX_HOW = "`dlp3d-eval data generic-shapes --count N --resolution 32 64` (or spec.generate(root, ...))"

register_dataset(
    DatasetSpec(
        name="generic-shapes-rgb",
        kind="voxels",
        channels=3,
        load=_load_voxels("rgb"),
        is_available=_available(VOXEL_DIR),
        generate=generate_voxels,
        instructions=f"generated locally: {_VOX_HOW}",
        summary="GenericShapes RGB voxels: 3-7 coloured primitives on a table, mean RGB per voxel",
        tags=("synthetic", "voxels", "rgb", "paper:GenericShapes"),
        family=GENERIC_SHAPES,
    )
)
register_dataset(
    DatasetSpec(
        name="generic-shapes-occ",
        kind="voxels",
        channels=1,
        load=_load_voxels("occ"),
        is_available=_available(VOXEL_DIR),
        generate=generate_voxels,
        instructions=f"generated locally: {_VOX_HOW}",
        summary="GenericShapes occupancy voxels (same scenes and files as generic-shapes-rgb)",
        tags=("synthetic", "voxels", "occupancy", "paper:GenericShapes"),
        family=GENERIC_SHAPES,
    )
)
register_dataset(
    DatasetSpec(
        name="generic-shapes-rgbd",
        kind="rgbd",
        channels=4,
        load=_load_rgbd(RGBD_DIR),
        is_available=_available(RGBD_DIR),
        generate=_generate_rgbd("generic"),
        instructions="generated locally: `dlp3d-eval data generic-shapes-rgbd --count N --image-size 64`",
        summary="GenericShapes scenes rendered to RGB-D (MuJoCo) with per-pixel instance masks",
        tags=("synthetic", "rgbd", "paper:BlenderShapes"),
        family=GENERIC_SHAPES,
    )
)
register_dataset(
    DatasetSpec(
        name="2d-generic-shapes",
        kind="rgbd",
        channels=4,
        load=_load_rgbd(SHAPES2D_DIR),
        is_available=_available(SHAPES2D_DIR),
        generate=_generate_rgbd("2d"),
        instructions="generated locally: `dlp3d-eval data 2d-generic-shapes --count N --image-size 64`",
        summary="flat 2D shapes placed in 3D above a table, rendered to RGB-D with instance masks",
        tags=("synthetic", "rgbd", "paper:2DGenericShapes"),
        family=GENERIC_SHAPES,
    )
)
