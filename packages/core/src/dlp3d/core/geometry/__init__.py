"""Geometry: RGB-D back-projection, multi-view fusion, AABB cropping, voxelisation, coordinates and PLY I/O.

All functions are vectorised numpy and accept numpy arrays or torch tensors (returned values are numpy).
Conventions are those of docs/ARCHITECTURE.md (``[C, D, H, W]`` with D<->z, H<->y, W<->x; (x, y, z) positions;
``align_corners=False`` normalised coordinates; OpenCV cameras with camera-to-world ``T_wc``).
"""

from .camera import (
    BackprojectResult,
    backproject,
    check_camera,
    fuse_views,
    intrinsics_from_fovy,
    project,
    valid_depth_mask,
)
from .coords import (
    grid_shape,
    index_to_normalized,
    normalized_to_world,
    voxel_centers,
    voxel_size,
    world_to_normalized,
)
from .ply import read_ply, write_ply
from .pointcloud import PointCloud, concatenate
from .voxel import CropResult, VoxelGrid, crop_to_box, grid_to_points, majority_vote, voxelize

__all__ = [
    "BackprojectResult",
    "CropResult",
    "PointCloud",
    "VoxelGrid",
    "backproject",
    "check_camera",
    "concatenate",
    "crop_to_box",
    "fuse_views",
    "grid_shape",
    "grid_to_points",
    "index_to_normalized",
    "intrinsics_from_fovy",
    "majority_vote",
    "normalized_to_world",
    "project",
    "read_ply",
    "valid_depth_mask",
    "voxel_centers",
    "voxel_size",
    "voxelize",
    "world_to_normalized",
    "write_ply",
]
