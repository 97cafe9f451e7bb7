"""The 2D-DLP baseline (DLPv3-style particles on the RGB channels), re-exported from core.

The model lives in :mod:`dlp3d.core.models.image` and is registered by core as ``2d-dlp`` (it is not
registered again here); this module only gives the baselines package a single place to import every
baseline from::

    from dlp3d.baselines.dlp2d import DLP2D, DLP2DConfig, build_2d_dlp
"""

from dlp3d.core.models.image.config import DLP2DConfig
from dlp3d.core.models.image.model import DLP2D
from dlp3d.core.models.image.register import build_2d_dlp

__all__ = ["DLP2D", "DLP2DConfig", "build_2d_dlp", "REGISTRY_NAME"]

REGISTRY_NAME = "2d-dlp"
