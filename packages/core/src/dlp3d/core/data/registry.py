"""Registry of datasets, by the names the CLI and the protocols use.

A dataset is described by a :class:`DatasetSpec`. Locally generatable datasets have ``generate``; external
ones (ShapeNet, UW RGB-D Scenes v2, official MimicGen, RLBench) have ``generate=None`` or a converter that
needs the user's files, and ``instructions`` saying where those files go.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "DatasetSpec",
    "DatasetUnavailableError",
    "register_dataset",
    "get_dataset_spec",
    "list_datasets",
    "load_dataset",
    "data_root",
]


class DatasetUnavailableError(FileNotFoundError):
    """The dataset's files are not on disk; the message says how to get or generate them."""


@dataclass(frozen=True)
class DatasetSpec:
    name: str
    kind: str  # "voxels" | "rgbd"
    channels: int  # model-input channels: 3 (RGB voxels), 1 (occupancy), 4 (RGB-D)
    load: Callable[..., Any]  # load(root: Path, split: str, **options) -> torch Dataset
    is_available: Callable[[Path], bool]
    generate: Callable[..., Any] | None = None  # generate(root: Path, **options); None: external only
    instructions: str = ""
    summary: str = ""
    tags: tuple[str, ...] = field(default_factory=tuple)
    # RGB-D only: ``load(..., image_size=N)`` resizes the images to N×N (fixed-size datasets: False)
    resizable: bool = False


_DATASETS: dict[str, DatasetSpec] = {}
_PROVIDERS = ("dlp3d.core.data.zoo", "dlp3d.policy.data")


def data_root(root: str | os.PathLike | None = None) -> Path:
    """The data directory: ``root`` if given, else ``$DLP3D_DATA``, else ``./data``."""
    return Path(root or os.environ.get("DLP3D_DATA", "data")).expanduser()


def register_dataset(spec: DatasetSpec) -> None:
    _DATASETS[spec.name] = spec


def _ensure_registered() -> None:
    for mod in _PROVIDERS:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name is None or not mod.startswith(e.name):
                raise


def get_dataset_spec(name: str) -> DatasetSpec:
    if name not in _DATASETS:
        _ensure_registered()
    if name not in _DATASETS:
        raise KeyError(f"unknown dataset {name!r}; available: {', '.join(list_datasets())}")
    return _DATASETS[name]


def list_datasets() -> list[str]:
    _ensure_registered()
    return sorted(_DATASETS)


def load_dataset(name: str, split: str, root: str | os.PathLike | None = None, **options: Any):
    spec = get_dataset_spec(name)
    r = data_root(root)
    if not spec.is_available(r):
        how = f"generate it with `dlp3d-eval data {name}`" if spec.generate is not None else spec.instructions
        raise DatasetUnavailableError(f"dataset {name!r} is not present under {r}: {how}")
    return spec.load(r, split, **options)
