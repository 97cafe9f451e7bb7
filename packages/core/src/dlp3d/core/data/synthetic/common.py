"""Helpers shared by the synthetic generators: per-scene seeding, dataset directories, progress bars."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..format import MANIFEST_NAME, read_manifest

__all__ = ["scene_rng", "existing_manifest", "DatasetExistsError", "progress_bar", "run_scenes"]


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


def run_scenes(
    fn: Callable[..., list[Any]],
    count: int,
    *,
    workers: int,
    desc: str,
    progress: bool,
) -> list[Any]:
    """Runs ``fn(indices, on_done)`` over scenes ``0..count-1``; returns its per-scene results in index order.

    ``fn`` must be a picklable module-level callable (e.g. a ``functools.partial``) that handles the scenes in
    ``indices`` and returns one result per scene, calling ``on_done()`` after each one when it is not None.
    With ``workers <= 1`` it runs once in this process over all scenes (so it can keep one renderer);
    otherwise the scenes are split into chunks run by a pool of ``workers`` spawned processes. Scenes draw
    from their own random streams (:func:`scene_rng`), so the results do not depend on ``workers``.
    """
    if workers < 1:
        raise ValueError(f"workers: need at least 1, got {workers}")
    indices = list(range(count))
    with progress_bar(count, desc, progress) as bar:
        if workers == 1 or count == 1:
            return fn(indices, lambda: bar.update(1))
        import concurrent.futures as cf
        import multiprocessing as mp

        size = max(1, -(-count // (workers * 4)))
        chunks = [indices[i : i + size] for i in range(0, count, size)]
        results: dict[int, list[Any]] = {}
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(fn, c, None): k for k, c in enumerate(chunks)}
            for fut in cf.as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()
                bar.update(len(chunks[k]))
        return [r for k in range(len(chunks)) for r in results[k]]
