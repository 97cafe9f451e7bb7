"""Helpers shared by the synthetic generators: per-scene seeding, dataset directories, progress bars."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..format import MANIFEST_NAME, read_manifest

__all__ = ["scene_rng", "existing_manifest", "DatasetExistsError", "progress_bar"]


class DatasetExistsError(FileExistsError):
    """A dataset directory already holds a dataset made with a different generator configuration."""


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The random generator of scene ``index``: independent of the scene count and of generation order."""
    return np.random.default_rng([int(seed), int(index)])


def existing_manifest(
    dataset_dir: str | os.PathLike, generator: dict[str, Any], overwrite: bool
) -> dict | None:
    """The dataset's manifest if it was made by the same ``generator`` block; None if there is none.

    Raises:
        DatasetExistsError: a dataset from another configuration is there and ``overwrite`` is False.
    """
    path = Path(dataset_dir) / MANIFEST_NAME
    if not path.exists() or overwrite:
        return None
    m = read_manifest(dataset_dir)
    if m.get("generator") != generator:
        raise DatasetExistsError(
            f"{dataset_dir} holds a dataset generated with another configuration "
            f"({m.get('generator')} != {generator}); pass overwrite=True (--overwrite) or choose another "
            "--root"
        )
    return m


def progress_bar(total: int, desc: str, enabled: bool):
    """A tqdm progress bar (a no-op one when ``enabled`` is False)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="scene", disable=not enabled, dynamic_ncols=True)
