"""Image-space particle models: 2D-DLP (DLPv3-style) and 3D-DLP-D (RGB-D), plus multi-view 2D-DLP.

See :mod:`.model` for the pipeline, :mod:`.compositing` for the exact compositing formula and
:mod:`.losses` for the ELBO terms.
"""

from .config import DLP2DConfig, DLP3DDConfig, ImageDLPConfig
from .model import DLP2D, DLP3DD, ImageDLP
from .multiview import encode_multiview

__all__ = ["DLP2DConfig", "DLP3DDConfig", "ImageDLPConfig", "DLP2D", "DLP3DD", "ImageDLP", "encode_multiview"]
