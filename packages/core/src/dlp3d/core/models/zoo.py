"""Importing this module registers every core model (voxel and image families) in the model registry."""

import importlib

for _mod in ("dlp3d.core.models.voxel.register", "dlp3d.core.models.image.register"):
    try:
        importlib.import_module(_mod)
    except ModuleNotFoundError as _e:  # a family not built yet in this checkout
        if _e.name is None or not _mod.startswith(_e.name):
            raise
