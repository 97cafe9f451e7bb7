"""The :class:`PointCloud` container: world-frame points with optional colours and instance labels."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._arrays import as_colors, as_labels, as_points

__all__ = ["PointCloud", "concatenate"]


@dataclass
class PointCloud:
    """A coloured, optionally labelled point cloud.

    Attributes:
        points: ``[N, 3]`` float64 world coordinates (x, y, z), metres.
        colors: ``[N, 3]`` float32 RGB in [0, 1], or None.
        labels: ``[N]`` int64 instance labels (0 = table/background, k >= 1 = object k), or None.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    labels: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.points = as_points(self.points)
        n = self.points.shape[0]
        if self.colors is not None:
            self.colors = as_colors(self.colors, n)
        if self.labels is not None:
            self.labels = as_labels(self.labels, n)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def select(self, mask: np.ndarray) -> PointCloud:
        """The sub-cloud where boolean ``mask [N]`` is true (or at integer indices ``mask``)."""
        return PointCloud(
            self.points[mask],
            None if self.colors is None else self.colors[mask],
            None if self.labels is None else self.labels[mask],
        )

    def colors_uint8(self) -> np.ndarray | None:
        """Colours as ``[N, 3]`` uint8 (rounded), or None."""
        if self.colors is None:
            return None
        return np.clip(np.rint(self.colors * 255.0), 0, 255).astype(np.uint8)


def concatenate(clouds: list[PointCloud]) -> PointCloud:
    """Concatenates clouds. Colours/labels are kept only if every cloud has them (else a ValueError)."""
    if not clouds:
        return PointCloud(np.zeros((0, 3)))
    has_c = [c.colors is not None for c in clouds]
    has_l = [c.labels is not None for c in clouds]
    if any(has_c) and not all(has_c):
        raise ValueError("concatenate: some clouds have colours and some do not")
    if any(has_l) and not all(has_l):
        raise ValueError("concatenate: some clouds have labels and some do not")
    return PointCloud(
        np.concatenate([c.points for c in clouds], 0),
        np.concatenate([c.colors for c in clouds], 0) if all(has_c) else None,
        np.concatenate([c.labels for c in clouds], 0) if all(has_l) else None,
    )
