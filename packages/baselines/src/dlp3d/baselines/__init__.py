"""dlp3d.baselines — the reconstruction baselines of the 3D-DLP paper, registered in the core model registry.

Importing this package registers ``ae``, ``vae`` (RGB voxels, occupancy voxels, RGB-D), ``savi`` and
``slate`` (RGB-D). The 2D-DLP baseline is core's ``2d-dlp`` model, re-exported as
:mod:`dlp3d.baselines.dlp2d`.

One folder per model: ``<model>/configuration_<model>.py`` (the config dataclass) and
``<model>/modeling_<model>.py`` (the ``nn.Module`` and its ``build`` function).
"""

from dlp3d.baselines import register as _register  # noqa: F401  (registers the models)

__all__: list[str] = []
