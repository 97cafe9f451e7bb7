"""PyTorch ``Dataset`` readers of the on-disk format (:mod:`dlp3d.core.data.format`).

They return exactly the sample dicts of docs/ARCHITECTURE.md:

* :class:`VoxelDataset`: ``x`` ``[3, D, H, W]`` (RGB) or ``[1, D, H, W]`` (occupancy) float32, ``occ``
  ``[1, D, H, W]`` float32 in {0, 1}, ``labels`` ``[D, H, W]`` int64, ``index`` int.
* :class:`RGBDDataset`: ``x`` ``[4, H, W]`` (RGB + depth normalised by ``(d - near) / (far - near)``, clipped
  to [0, 1], invalid -> 1), ``rgb`` ``[3, H, W]``, ``depth`` ``[1, H, W]`` (metric, 0 invalid), ``valid``
  ``[1, H, W]`` bool, ``labels`` ``[H, W]`` int64, ``K`` ``[3, 3]``, ``T_wc`` ``[4, 4]``, ``near``, ``far``,
  ``index``; with several views requested, every image/camera entry gets a leading ``V`` axis.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from .format import SPLITS, dense_from_sparse, grid_key, read_manifest, read_rgbd_sample, read_voxel_sample
from .registry import DatasetUnavailableError

__all__ = ["VoxelDataset", "RGBDDataset", "MissingResolutionError", "rgbd_to_input"]


class MissingResolutionError(DatasetUnavailableError):
    """The dataset exists but not at the requested voxel resolution."""


def _check_split(split: str, manifest: dict[str, Any], where: Path) -> list[str]:
    if split not in SPLITS:
        raise ValueError(f"split: expected one of {list(SPLITS)}, got {split!r}")
    ids = manifest["splits"][split]
    if not ids:
        raise DatasetUnavailableError(f"{where}: split {split!r} is empty (the dataset has too few scenes)")
    return ids


class VoxelDataset(Dataset):
    """Sparse voxel dataset reader.

    Args:
        dataset_dir: the dataset directory (holding ``manifest.json``).
        split: "train" | "val" | "test".
        resolution: grid resolution (int N or (D, H, W)); must have been generated.
        channels: "rgb" -> ``x`` is the RGB grid ``[3, D, H, W]``; "occ" -> ``x`` is the occupancy
            ``[1, D, H, W]``.
        verify: check each file's SHA-256 against the manifest on every read (cheap; catches corruption).
    """

    def __init__(
        self,
        dataset_dir: str | os.PathLike,
        split: str,
        *,
        resolution: int | Sequence[int],
        channels: Literal["rgb", "occ"] = "rgb",
        verify: bool = True,
    ):
        if channels not in ("rgb", "occ"):
            raise ValueError(f"channels: expected 'rgb' or 'occ', got {channels!r}")
        self.root = Path(dataset_dir)
        self.manifest = read_manifest(self.root)
        if self.manifest.get("kind") != "voxels":
            raise ValueError(f"{self.root}: not a voxel dataset (kind={self.manifest.get('kind')!r})")
        key = grid_key(resolution)  # type: ignore[arg-type]
        grids = self.manifest.get("grids", {})
        if key not in grids:
            name = self.manifest.get("name", self.root.name)
            have = ", ".join(sorted(grids)) or "none"
            raise MissingResolutionError(
                f"{self.root}: no voxel grids at resolution {key} (available: {have}). Add them with "
                f"`dlp3d-eval data {name} --resolution {key.split('x')[0]} --root {self.root.parent}` "
                "(re-voxelises the stored point clouds), or pass generate_missing=True to the loader"
            )
        g = grids[key]
        if channels == "rgb" and not g.get("has_rgb", False):
            raise ValueError(f"{self.root}: grids {key} store no colours; use channels='occ'")
        self.split = split
        self.channels = channels
        self.verify = verify
        self.shape = tuple(g["shape"])
        self._dir = self.root / g["dir"]
        self._files: dict[str, str] = g["files"]
        self.ids = _check_split(split, self.manifest, self.root)
        self.pmin = np.asarray(self.manifest["workspace"]["pmin"], dtype=np.float64)
        self.pmax = np.asarray(self.manifest["workspace"]["pmax"], dtype=np.float64)

    def __len__(self) -> int:
        return len(self.ids)

    def path(self, index: int) -> Path:
        return self._dir / f"{self.ids[index]}.npz"

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self.ids):
            raise IndexError(f"index {index} out of range for split {self.split!r} of size {len(self.ids)}")
        name = f"{self.ids[index]}.npz"
        sha = self._files[name] if self.verify else None
        sample = read_voxel_sample(self._dir / name, expected_sha256=sha)
        rgb, occ, labels = dense_from_sparse(sample)
        occ_t = torch.from_numpy(occ)
        x = torch.from_numpy(rgb) if self.channels == "rgb" else occ_t.clone()
        return {"x": x, "occ": occ_t, "labels": torch.from_numpy(labels), "index": index}


def rgbd_to_input(rgb: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor, near: float, far: float):
    """``x [..., 4, H, W]`` from ``rgb [..., 3, H, W]``, metric ``depth [..., 1, H, W]`` and ``valid``:
    depth normalised by ``(d - near) / (far - near)``, clipped to [0, 1], invalid depth -> 1."""
    dn = ((depth - near) / (far - near)).clamp(0.0, 1.0)
    dn = torch.where(valid, dn, torch.ones_like(dn))
    return torch.cat([rgb, dn], dim=-3)


class RGBDDataset(Dataset):
    """RGB-D dataset reader.

    Args:
        dataset_dir: the dataset directory (holding ``manifest.json``).
        split: "train" | "val" | "test".
        views: which stored camera views a sample holds:
            ``"all"`` — every stored view (a leading ``V`` axis when more than one is stored);
            an int — that single view (no ``V`` axis); a list of ints — those views (always a ``V`` axis);
            ``"each"`` — every (scene, view) pair is its own single-view sample.
        resolution: if given, the image side the caller expects (a mismatch raises
            :class:`MissingResolutionError` saying how to regenerate).
        verify: check each file's SHA-256 against the manifest on every read.
    """

    def __init__(
        self,
        dataset_dir: str | os.PathLike,
        split: str,
        *,
        views: str | int | Sequence[int] = "all",
        resolution: int | None = None,
        verify: bool = True,
    ):
        self.root = Path(dataset_dir)
        self.manifest = read_manifest(self.root)
        if self.manifest.get("kind") != "rgbd":
            raise ValueError(f"{self.root}: not an RGB-D dataset (kind={self.manifest.get('kind')!r})")
        size = list(self.manifest.get("image_size", []))
        if resolution is not None and size != [int(resolution)] * 2:
            name = self.manifest.get("name", self.root.name)
            raise MissingResolutionError(
                f"{self.root}: stores {'x'.join(map(str, size))} images, not {resolution}x{resolution}. "
                f"Regenerate with `dlp3d-eval data {name} --image-size {resolution} --overwrite "
                f"--root {self.root.parent}`"
            )
        self.n_views = int(self.manifest["n_views"])
        self.split = split
        self.verify = verify
        self.ids = _check_split(split, self.manifest, self.root)
        self._dir = self.root / self.manifest["samples"]["dir"]
        self._files: dict[str, str] = self.manifest["samples"]["files"]
        self._each = views == "each"
        if views in ("all", "each"):
            sel: list[int] = list(range(self.n_views))
            self._stack = views == "all" and self.n_views > 1
        elif isinstance(views, (int, np.integer)) and not isinstance(views, bool):
            sel, self._stack = [int(views)], False
        elif isinstance(views, Sequence) and not isinstance(views, str) and len(views) > 0:
            sel, self._stack = [int(v) for v in views], True
        else:
            raise ValueError(f"views: expected 'all', 'each', an int or a list of ints, got {views!r}")
        bad = [v for v in sel if not 0 <= v < self.n_views]
        if bad:
            raise ValueError(f"views: {bad} out of range; this dataset stores {self.n_views} view(s)")
        self.views = sel

    def __len__(self) -> int:
        return len(self.ids) * (self.n_views if self._each else 1)

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for split {self.split!r} of size {len(self)}")
        scene, views = divmod(index, self.n_views) if self._each else (index, None)
        sel = [views] if self._each else self.views
        name = f"{self.ids[scene]}.npz"
        s = read_rgbd_sample(self._dir / name, expected_sha256=self._files[name] if self.verify else None)
        rgb = torch.from_numpy(s.rgb[sel]).permute(0, 3, 1, 2).float() / 255.0  # [V, 3, H, W]
        depth = torch.from_numpy(s.depth[sel]).unsqueeze(1)  # [V, 1, H, W]
        valid = torch.isfinite(depth) & (depth > 0)
        depth = torch.where(valid, depth, torch.zeros_like(depth))
        out = {
            "x": rgbd_to_input(rgb, depth, valid, s.near, s.far),
            "rgb": rgb,
            "depth": depth,
            "valid": valid,
            "labels": torch.from_numpy(s.labels[sel]),
            "K": torch.from_numpy(s.K[sel]).float(),
            "T_wc": torch.from_numpy(s.T_wc[sel]).float(),
        }
        if not self._stack:
            out = {k: v[0] for k, v in out.items()}
        out.update(near=float(s.near), far=float(s.far), index=index)
        return out
