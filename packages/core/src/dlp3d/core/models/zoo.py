"""Importing this module registers every core model (voxel and image families) in the model registry."""

import dlp3d.core.models.image.register  # noqa: F401
import dlp3d.core.models.voxel.register  # noqa: F401
