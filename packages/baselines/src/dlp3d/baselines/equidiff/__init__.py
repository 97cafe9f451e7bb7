"""EquiDiff (voxel only): C4-equivariant diffusion policy on RGB voxel grids (plain-torch group convolutions).

from dlp3d.baselines.equidiff import EquiDiffPolicy, get_equidiff_preset, VoxelWindows, train_equidiff
"""

from .configuration_equidiff import PRESETS, EquiDiffConfig, EquiDiffTrainConfig, get_equidiff_preset
from .group_conv import C4FieldNorm, C4GroupConv3d, C4LiftingConv3d, orientation_features, rot_z, rotate_xy
from .modeling_equidiff import C4VoxelEncoder, EquiDiffPolicy, EquivariantNormalizer
from .training import KIND, EquiDiffTrainResult, VoxelWindows, load_equidiff, train_equidiff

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
    "EquiDiffTrainResult",
    "VoxelWindows",
    "load_equidiff",
    "train_equidiff",
]
