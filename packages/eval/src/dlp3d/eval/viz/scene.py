"""Array helpers shared by the rerun recordings and the PNG figures (numpy, one sample at a time)."""

from __future__ import annotations

import numpy as np
import torch

__all__ = [
    "to_np",
    "voxel_points",
    "project_top",
    "entity_assignment",
    "sample_of",
    "particle_colors",
    "owner_colors",
]

#: background (and unassigned) colour of the "coloured by owning particle" views
BACKGROUND_COLOR = (0.62, 0.62, 0.62)


def to_np(t) -> np.ndarray | None:
    if t is None:
        return None
    if isinstance(t, torch.Tensor):
        return t.detach().float().cpu().numpy()
    return np.asarray(t)


def sample_of(t, i: int):
    return None if t is None else t[i]


def voxel_centres(shape: tuple[int, int, int]) -> np.ndarray:
    """Normalised (x, y, z) centres ``[D, H, W, 3]`` of a ``[D, H, W]`` grid (align_corners=False)."""
    D, H, W = shape
    z, y, x = np.meshgrid(*[(2 * np.arange(n) + 1) / n - 1 for n in (D, H, W)], indexing="ij")
    return np.stack([x, y, z], -1).astype(np.float32)


def voxel_points(vox: np.ndarray, occupied: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``[N, 3]`` (normalised x, y, z) and uint8 colours ``[N, 3]`` of the occupied voxels.

    vox: ``[C, D, H, W]`` (C = 3 RGB or 1 occupancy → grey); occupied: ``[D, H, W]`` bool.
    """
    pos = voxel_centres(occupied.shape)[occupied]
    if vox.shape[0] == 3:
        col = np.moveaxis(vox, 0, -1)[occupied]
    else:
        col = np.repeat(np.full((int(occupied.sum()), 1), 0.7, np.float32), 3, 1)
    return pos, (np.clip(col, 0, 1) * 255).astype(np.uint8)


def project_top(vox: np.ndarray, occupied: np.ndarray) -> np.ndarray:
    """Top view ``[H, W, 3]`` in [0, 1]: the colour of the highest occupied voxel (largest z) per column.

    vox ``[C, D, H, W]``, occupied ``[D, H, W]``; empty columns are white. Row 0 is the largest y.
    """
    D = occupied.shape[0]
    top = D - 1 - np.argmax(occupied[::-1], axis=0)  # [H, W] highest occupied index along D
    any_occ = occupied.any(0)
    if vox.shape[0] == 3:
        col = np.take_along_axis(np.moveaxis(vox, 0, -1), top[None, :, :, None], 0)[0]
    else:  # occupancy: shade by height
        col = np.repeat((0.25 + 0.6 * top / max(D - 1, 1))[..., None], 3, -1)
    img = np.where(any_occ[..., None], np.clip(col, 0, 1), 1.0)
    return img[::-1].astype(np.float32)


def entity_assignment(
    masks: np.ndarray, bg: np.ndarray | None, occupied: np.ndarray, thresh: float = 0.1
) -> np.ndarray:
    """Per-element entity index: argmax over ``masks [E, *S]`` (+ background as index E); -1 where the
    largest mask is below ``thresh`` or the element is not ``occupied``."""
    stack = masks if bg is None else np.concatenate([masks, bg], 0)
    a = stack.argmax(0)
    a = np.where((stack.max(0) >= thresh) & occupied, a, -1)
    return a


def particle_colors(n: int) -> np.ndarray:
    """``[n, 3]`` float colours in [0, 1], one per particle index, the same in every recording and figure:
    matplotlib's tab20 (then hues spaced by the golden ratio past 20), so neighbours differ strongly."""
    import colorsys

    from matplotlib import colormaps

    tab = np.asarray(colormaps["tab20"].colors, dtype=np.float32)
    order = np.r_[0:20:2, 1:20:2]  # the saturated half of tab20 first
    cols = [
        tab[order[i]] if i < 20 else colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.75, 0.9) for i in range(n)
    ]
    return np.asarray(cols, dtype=np.float32).reshape(n, 3)


def owner_colors(assignment: np.ndarray, n_entities: int) -> np.ndarray:
    """``[*S, 3]`` colour of each element's owning entity (:func:`entity_assignment`): particle ``e`` gets
    ``particle_colors(E)[e]``, the background (index E) and unassigned elements (-1) grey."""
    pal = np.concatenate([particle_colors(n_entities), np.asarray([BACKGROUND_COLOR] * 2, np.float32)], 0)
    idx = np.where(assignment < 0, n_entities + 1, assignment)
    return pal[idx]
