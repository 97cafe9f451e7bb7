"""What the importers share: the error for bad user files, the name and box checks, and per-scene stats."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "SourceFileError",
    "IMPORTED_KEY",
    "check_name",
    "check_box",
    "check_labels",
    "SceneStats",
]

#: manifest key that marks a dataset as imported (and tells the discovery in :mod:`.register` about it)
IMPORTED_KEY = "imported"
_NAME = re.compile(r"^[a-z0-9][a-z0-9._-]*$")


class SourceFileError(ValueError):
    """One of the user's input files cannot be imported; the message starts with the file's path."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def check_name(name: str) -> str:
    """A dataset name that is a plain directory name and not one of the registered datasets."""
    from ..registry import list_registered

    if not _NAME.match(name or ""):
        raise ValueError(
            f"--name {name!r}: use lower-case letters, digits, '.', '_' and '-' (it becomes the directory "
            "<root>/<name>/ and the name given to --dataset)"
        )
    if name in list_registered():
        raise ValueError(f"--name {name!r} is a built-in dataset; choose another name")
    return name


def check_box(box: Any) -> tuple[list[float], list[float]]:
    """``(pmin, pmax)`` of ``[xmin, ymin, zmin, xmax, ymax, zmax]`` (metres; finite, min < max per axis)."""
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    if b.shape != (6,) or not np.all(np.isfinite(b)):
        raise ValueError(f"--box: expected 6 finite numbers XMIN YMIN ZMIN XMAX YMAX ZMAX, got {list(box)}")
    lo, hi = b[:3], b[3:]
    if np.any(lo >= hi):
        raise ValueError(
            f"--box: need XMIN < XMAX, YMIN < YMAX, ZMIN < ZMAX, got {lo.tolist()} .. {hi.tolist()}"
        )
    return lo.tolist(), hi.tolist()


def check_labels(path: Path, labels: np.ndarray, n: int, what: str) -> np.ndarray:
    """Per-point (or per-pixel) labels as int64: ``n`` integers >= 0 (0 background, k >= 1 object k)."""
    labels = np.asarray(labels)
    if labels.size != n:
        raise SourceFileError(path, f"{labels.size} labels for {n} {what} (one label per {what[:-1]} needed)")
    if labels.size and not np.issubdtype(labels.dtype, np.integer):
        if not np.all(np.isfinite(labels)) or np.any(labels != np.round(labels)):
            raise SourceFileError(path, "labels must be integers")
    labels = labels.reshape(-1).astype(np.int64)
    if labels.size and labels.min() < 0:
        raise SourceFileError(
            path, f"negative label {int(labels.min())}: use 0 for table/background and k >= 1 for object k"
        )
    return labels


@dataclass
class SceneStats:
    """What the import kept and dropped of one scene (recorded per scene in the manifest)."""

    sources: list[str]
    n_points: int = 0
    n_nonfinite: int = 0
    n_outside: int = 0
    n_kept: int = 0
    labels: str = "none"
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "sources": self.sources,
            "n_points": self.n_points,
            "n_nonfinite": self.n_nonfinite,
            "n_outside": self.n_outside,
            "n_kept": self.n_kept,
            "labels": self.labels,
            **self.extra,
        }
