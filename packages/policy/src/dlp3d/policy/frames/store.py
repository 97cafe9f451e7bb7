"""Reading a frame extraction (see :mod:`dlp3d.policy.frames.extract` for the layout).

:class:`FrameStore` opens an extraction directory, validates its manifest and opens shards lazily (each
shard's
SHA-256 is checked against the manifest the first time this process opens it). Frames are addressed by
``(demo, t)``; a split's frames are the frames of its demos.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from dlp3d.core.data.format import read_manifest
from dlp3d.core.io import CorruptFileError, sha256_file

from .extract import FRAMES_FORMAT, vox_key

__all__ = ["FrameStore", "Trajectory"]

_REMEDY = "delete the extraction directory (or the shard) and re-run `dlp3d-eval data frames`"


class Trajectory(dict):
    """One demo's per-frame arrays: ``actions [T, A]``, ``proprio [T, 10]``, ``states [T, S]``; voxels and
    images are fetched per frame with :meth:`FrameStore.voxels` / :meth:`FrameStore.rgbd`."""


class FrameStore:
    """Read access to one extraction directory.

    Attributes:
        root: the directory. manifest: validated manifest. task: task name. demos: demo names (all shards).
        resolutions: stored voxel resolutions. pmin, pmax: workspace box. cameras: camera names.
    """

    def __init__(self, root: str | os.PathLike, verify: bool = True):
        self.root = Path(root)
        if not (self.root / "manifest.json").exists():
            raise FileNotFoundError(
                f"{self.root}: no frame extraction here (manifest.json missing); run `dlp3d-eval data frames`"
            )
        m = read_manifest(self.root)
        if m.get("kind") != FRAMES_FORMAT:
            raise CorruptFileError(
                self.root / "manifest.json", f"kind {m.get('kind')!r}, expected {FRAMES_FORMAT}"
            )
        self.manifest = m
        self.task = m["task"]
        self.resolutions = [int(r) for r in m["resolutions"]]
        self.cameras = list(m["cameras"])
        self.pmin = np.asarray(m["workspace"]["pmin"], dtype=np.float64)
        self.pmax = np.asarray(m["workspace"]["pmax"], dtype=np.float64)
        self.near, self.far = float(m["near"]), float(m["far"])
        self.demos = sorted(m["shards"], key=lambda n: (len(n), n))
        self.verify = verify
        self._open: dict[str, h5py.File] = {}
        self._verified: set[str] = set()

    def __getstate__(self):  # DataLoader workers reopen files
        s = dict(self.__dict__)
        s["_open"] = {}
        return s

    def split(self, split: str) -> list[str]:
        if split not in self.manifest["splits"]:
            raise ValueError(f"split: expected one of {list(self.manifest['splits'])}, got {split!r}")
        return list(self.manifest["splits"][split])

    def num_frames(self, demo: str) -> int:
        return int(self.manifest["shards"][demo]["frames"])

    def shard(self, demo: str) -> h5py.File:
        if demo in self._open:
            return self._open[demo]
        if demo not in self.manifest["shards"]:
            raise KeyError(f"{self.root}: no demo {demo!r} (has {len(self.demos)})")
        info = self.manifest["shards"][demo]
        path = self.root / info["file"]
        if not path.exists():
            raise CorruptFileError(path, "listed in the manifest but missing", _REMEDY)
        if self.verify and demo not in self._verified:
            if sha256_file(path) != info["sha256"]:
                raise CorruptFileError(
                    path, "SHA-256 does not match the manifest (changed or truncated)", _REMEDY
                )
            self._verified.add(demo)
        try:
            h = h5py.File(path, "r")
        except OSError as e:
            raise CorruptFileError(
                path, f"not a readable HDF5 shard, truncated or corrupt ({e})", _REMEDY
            ) from e
        self._open[demo] = h
        return h

    def _get(self, demo: str, key: str, index=()):
        h = self.shard(demo)
        if key not in h:
            raise CorruptFileError(Path(h.filename), f"shard lacks '{key}'", _REMEDY)
        try:
            return h[key][index]
        except (OSError, RuntimeError) as e:
            raise CorruptFileError(Path(h.filename), f"cannot read '{key}' ({e})", _REMEDY) from e

    def trajectory(self, demo: str) -> Trajectory:
        """``actions [T, A]``, ``proprio [T, 10]``, ``states [T, S]`` (numpy) plus ``demo`` and ``frames``."""
        tr = Trajectory(
            actions=np.asarray(self._get(demo, "actions")),
            proprio=np.asarray(self._get(demo, "proprio")),
            states=np.asarray(self._get(demo, "states")),
        )
        tr["demo"], tr["frames"] = demo, self.num_frames(demo)
        return tr

    def voxels(self, demo: str, t: int, resolution: int) -> dict[str, np.ndarray]:
        """Dense frame ``t``: ``rgb [3, D, H, W]`` float32 [0, 1], ``occ [1, D, H, W]`` {0, 1}, ``labels
        [D, H, W]`` int64 (-1 empty)."""
        if resolution not in self.resolutions:
            raise KeyError(
                f"{self.root}: no {resolution}^3 grids (stored: {self.resolutions}); re-extract with "
                f"`dlp3d-eval data frames --task {self.task} --resolution {resolution}` into a new directory"
            )
        key = vox_key(resolution)
        offs = self._get(demo, f"{key}/offsets")
        T = len(offs) - 1
        if not 0 <= t < T:
            raise IndexError(f"frame {t} out of range for {demo} ({T} frames)")
        a, b = int(offs[t]), int(offs[t + 1])
        coords = np.asarray(self._get(demo, f"{key}/coords", slice(a, b)), dtype=np.int64)
        rgb_s = np.asarray(self._get(demo, f"{key}/rgb", slice(a, b)))
        lab_s = np.asarray(self._get(demo, f"{key}/labels", slice(a, b)), dtype=np.int64)
        D, H, W = (int(v) for v in self.shard(demo)[key].attrs["shape"])
        if coords.size and (coords.min() < 0 or np.any(coords.max(0) >= (D, H, W))):
            raise CorruptFileError(Path(self.shard(demo).filename), f"{key} coords outside the grid", _REMEDY)
        d, h, w = coords.T
        occ = np.zeros((1, D, H, W), dtype=np.float32)
        occ[0, d, h, w] = 1.0
        rgb = np.zeros((3, D, H, W), dtype=np.float32)
        rgb[:, d, h, w] = rgb_s.T.astype(np.float32) / np.float32(255.0)
        labels = np.full((D, H, W), -1, dtype=np.int64)
        labels[d, h, w] = lab_s
        return {"rgb": rgb, "occ": occ, "labels": labels}

    def rgbd(self, demo: str, t: int, views: list[int] | None = None) -> dict[str, Any]:
        """Frame ``t``'s images: ``rgb [V, H, W, 3]`` uint8, ``depth [V, H, W]`` float32, ``seg [V, H, W]``
        int64, ``K [V, 3, 3]``, ``T_wc [V, 4, 4]`` (views: camera indices, default all)."""
        views = list(range(len(self.cameras))) if views is None else list(views)
        h = self.shard(demo)
        depth = np.asarray(self._get(demo, "depth", (t,)))[views]
        if not np.all(np.isfinite(depth)):
            raise CorruptFileError(Path(h.filename), f"frame {t} depth has NaN/inf", _REMEDY)
        seg = np.asarray(self._get(demo, "seg", (t,)))[views].astype(np.int64) if "seg" in h else None
        return {
            "rgb": np.asarray(self._get(demo, "rgb", (t,)))[views],
            "depth": depth,
            "seg": seg if seg is not None else np.zeros(depth.shape, dtype=np.int64),
            "K": np.asarray(self._get(demo, "K"))[views],
            "T_wc": np.asarray(self._get(demo, "T_wc", (t,)))[views],
        }

    def close(self) -> None:
        for h in self._open.values():
            h.close()
        self._open.clear()

    def info(self) -> dict[str, Any]:
        return {
            k: self.manifest[k]
            for k in ("task", "source", "resolutions", "image_size", "cameras", "workspace")
        } | {
            "demos": len(self.demos),
            "frames": int(sum(self.num_frames(d) for d in self.demos)),
        }

    def __repr__(self) -> str:
        return f"FrameStore({json.dumps(self.info()['source'])}, task={self.task}, demos={len(self.demos)})"
