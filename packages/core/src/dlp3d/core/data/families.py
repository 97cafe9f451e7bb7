"""The paper's dataset families: which column of the paper's hyperparameter tables a dataset reads.

The voxel presets (:mod:`dlp3d.core.models.voxel.presets`) and the image presets
(:mod:`dlp3d.core.models.image.presets`) choose their ``paper`` hyperparameters, and the voxel ``cpu`` preset
its robot-frame fields, by a dataset's family. A dataset declares its family where it is registered
(:attr:`dlp3d.core.data.registry.DatasetSpec.family`); nothing is inferred from its name, so a user's dataset
called ``kitchen-scenes`` is not mistaken for a robot task. A dataset no registration names (an imported
one, or a name not registered at all) is in :data:`DEFAULT_FAMILY`, the generic defaults.
"""

from __future__ import annotations

__all__ = [
    "MIMICGEN",
    "GENERIC_SHAPES",
    "SHAPENET_SCENES",
    "RGBD_SD_V2",
    "FAMILIES",
    "DEFAULT_FAMILY",
    "check_family",
    "dataset_family",
]

MIMICGEN = "mimicgen"  # robot manipulation frames (MimicGen / robosuite tasks)
GENERIC_SHAPES = "generic-shapes"  # synthetic primitives on a table: the generic defaults
SHAPENET_SCENES = "shapenet-scenes"  # real-mesh objects on a table
RGBD_SD_V2 = "rgbd-sd-v2"  # UW RGB-D Scenes v2 (real tabletop scans)

FAMILIES = (MIMICGEN, GENERIC_SHAPES, SHAPENET_SCENES, RGBD_SD_V2)
DEFAULT_FAMILY = GENERIC_SHAPES


def check_family(family: str, dataset: str) -> str:
    """``family`` if it is one of :data:`FAMILIES`, else ValueError naming ``dataset`` and the families."""
    if family not in FAMILIES:
        raise ValueError(f"dataset {dataset!r}: unknown family {family!r}; families: {', '.join(FAMILIES)}")
    return family


def dataset_family(dataset: str) -> str:
    """The family ``dataset``'s registration declares; :data:`DEFAULT_FAMILY` for a name none has."""
    from .registry import get_dataset_spec

    try:
        return get_dataset_spec(dataset).family
    except KeyError:
        return DEFAULT_FAMILY
