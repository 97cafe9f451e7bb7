"""3D-DLP-VC (RGB voxels) and 3D-DLP-V (occupancy voxels): priors, STN, encoder, decoder, compositing,
losses."""

from dlp3d.core.models.voxel.config import DLP3DVoxelConfig
from dlp3d.core.models.voxel.model import DLP3DVoxel

__all__ = ["DLP3DVoxelConfig", "DLP3DVoxel"]
