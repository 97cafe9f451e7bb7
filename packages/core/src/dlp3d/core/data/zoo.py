"""Importing this module registers the core datasets (synthetic and external loaders)."""

import importlib

for _mod in ("dlp3d.core.data.synthetic.register", "dlp3d.core.data.external.register"):
    try:
        importlib.import_module(_mod)
    except ModuleNotFoundError as _e:
        if _e.name is None or not _mod.startswith(_e.name):
            raise
