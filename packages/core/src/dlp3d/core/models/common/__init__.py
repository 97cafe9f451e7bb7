"""Building blocks shared by the voxel and image particle models."""
