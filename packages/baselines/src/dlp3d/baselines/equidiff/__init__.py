"""EquiDiff (voxel only): C4-equivariant diffusion policy on RGB voxel grids (plain-torch group convolutions).

Importing it registers the ``equidiff`` policy family (:mod:`dlp3d.core.policies`); it trains with the
shared policy trainer (:func:`dlp3d.core.policies.train_policy`)::

    from dlp3d.baselines.equidiff import EquiDiffConfig, EquiDiffPolicy, VoxelWindows
"""

from .configuration_equidiff import PRESETS, EquiDiffConfig, EquiDiffTrainConfig, get_equidiff_preset
from .group_conv import C4FieldNorm, C4GroupConv3d, C4LiftingConv3d, orientation_features, rot_z, rotate_xy
from .modeling_equidiff import C4VoxelEncoder, EquiDiffPolicy, EquivariantNormalizer
from .windows import VoxelWindows

KIND = EquiDiffPolicy.name

__all__ = [
    "PRESETS",
    "EquiDiffConfig",
    "EquiDiffTrainConfig",
    "get_equidiff_preset",
    "C4FieldNorm",
    "C4GroupConv3d",
    "C4LiftingConv3d",
    "orientation_features",
    "rot_z",
    "rotate_xy",
    "C4VoxelEncoder",
    "EquiDiffPolicy",
    "EquivariantNormalizer",
    "KIND",
    "VoxelWindows",
]
