"""Registry of datasets, by the names the CLI and the protocols use.

A dataset is described by a :class:`DatasetSpec`. Locally generatable datasets have ``generate``; external
ones (ShapeNet, UW RGB-D Scenes v2, official MimicGen, RLBench) have ``generate=None`` or a converter that
needs the user's files, and ``instructions`` saying where those files go. Datasets imported from the user's
own files (``dlp3d-eval data ply`` / ``rgbd``) are found from their manifests under the data root
(:mod:`dlp3d.core.data.imported.register`) whenever a name is looked up that no built-in dataset has.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .families import DEFAULT_FAMILY, check_family

__all__ = [
    "DatasetSpec",
    "DatasetUnavailableError",
    "register_dataset",
    "get_dataset_spec",
    "list_datasets",
    "list_registered",
    "register_imported",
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
    # the paper's dataset family whose hyperparameters its presets use (:mod:`.families`; declared, never
    # inferred from the name)
    family: str = DEFAULT_FAMILY

    def __post_init__(self) -> None:
        check_family(self.family, self.name)


_DATASETS: dict[str, DatasetSpec] = {}


def data_root(root: str | os.PathLike | None = None) -> Path:
    """The data directory: ``root`` if given, else ``$DLP3D_DATA``, else ``./data``."""
    return Path(root or os.environ.get("DLP3D_DATA", "data")).expanduser()


def register_dataset(spec: DatasetSpec) -> None:
    _DATASETS[spec.name] = spec


def _ensure_registered() -> None:
    """Loads every installed ``dlp3d.datasets`` entry point (core's datasets and the packages above it)."""
    from dlp3d.core.plugins import load_plugins

    load_plugins("dlp3d.datasets")


_IMPORTED: dict[str, DatasetSpec] = {}


def register_imported(root: str | os.PathLike | None = None) -> list[str]:
    """Registers the imported datasets under ``root`` (a data root other than the default one, e.g. a
    command's ``--data-root``); returns their names."""
    from .imported.register import find_imported

    _ensure_registered()
    _discover_imported(root)
    return sorted(n for n in find_imported(data_root(root)) if n not in _DATASETS)


def _discover_imported(root: str | os.PathLike | None = None) -> None:
    """(Re)registers the imported datasets under the data root (those whose names no built-in one has)."""
    from .imported.register import find_imported, imported_spec

    for name, info in find_imported(data_root(root)).items():
        if name not in _DATASETS:
            _IMPORTED[name] = imported_spec(name, info)


def get_dataset_spec(name: str, root: str | os.PathLike | None = None) -> DatasetSpec:
    """The spec of a built-in dataset, else of an imported one under the data root (``root``, else
    $DLP3D_DATA, else ./data).

    Raises:
        KeyError: no such dataset; the message lists the known names.
    """
    if name not in _DATASETS:
        _ensure_registered()
    if name not in _DATASETS:
        _discover_imported(root)
        if name in _IMPORTED:
            return _IMPORTED[name]
        from dlp3d.core.plugins import missing_plugins_hint

        raise KeyError(
            f"unknown dataset {name!r}; available: {', '.join(list_datasets(imported=True)) or 'none'}"
            + missing_plugins_hint("dlp3d.datasets")
        )
    return _DATASETS[name]


def list_registered() -> list[str]:
    """The built-in datasets (registered by the packages), without the imported ones."""
    _ensure_registered()
    return sorted(_DATASETS)


def list_datasets(*, imported: bool = False) -> list[str]:
    """The built-in dataset names; with ``imported=True`` also those imported under the data root.

    The default leaves the imported ones out so that protocol runs over "all" datasets (and the leaderboard
    they feed) do not change with what a user happens to have imported; name them to use them.
    """
    _ensure_registered()
    if not imported:
        return sorted(_DATASETS)
    _discover_imported()
    return sorted({*_DATASETS, *_IMPORTED})


def load_dataset(name: str, split: str, root: str | os.PathLike | None = None, **options: Any):
    spec = get_dataset_spec(name, root)
    r = data_root(root)
    if not spec.is_available(r):
        how = f"generate it with `dlp3d-eval data {name}`" if spec.generate is not None else spec.instructions
        raise DatasetUnavailableError(f"dataset {name!r} is not present under {r}: {how}")
    return spec.load(r, split, **options)
