"""MimicGen datasets in the dataset registry: voxel frames, RGB-D frames, and per-demo trajectories.

Files under the data root (``$DLP3D_DATA`` or ``./data``)::

    mimicgen/<task>/demos.hdf5     demonstrations, robomimic layout (``dlp3d-eval data demos``), or an
                                   official MimicGen file copied/linked there (``stack_d0.hdf5``)
    mimicgen/<task>/frames/        frame extraction (``dlp3d-eval data frames``): manifest + per-demo shards

Registered names (``dlp3d.core.data.registry``):

* ``mimicgen`` (kind ``voxels``, 3 channels): fused agentview + sideview RGB voxel frames of one task.
  Options:
  ``task`` (default ``stack``), ``resolution`` (a stored grid size, default 64), ``stride`` (every k-th frame
  of each demo, default 1), ``frames_dir`` (another extraction directory), ``crop`` (a named workspace box of
  :data:`dlp3d.policy.frames.refuse.CROPS`, e.g. ``tight``: the frames re-fused onto it,
  ``<task>/frames-<crop>``, made by ``dlp3d-eval data refuse``). The demo source (scripted or
  official file, its fingerprint) is recorded in the manifest and exposed as ``dataset.source``.
* ``mimicgen-occ`` (``voxels``, 1 channel): the same frames, ``x`` = occupancy.
* ``mimicgen-rgbd`` (``rgbd``, 4 channels): the cameras' RGB-D images for 2D-DLP / 3D-DLP-D. Option
  ``camera``:
  ``agentview`` (default) or ``sideview`` (one view per sample), ``all`` (both views, a leading ``V`` axis),
  ``each`` (every (frame, camera) pair is a sample). Option ``image_size``: the side the images are resized to
  (the 2D model's size; default: the capture size) — colour through
  :func:`dlp3d.policy.frames.images.rgb_to_model_input`, the same function the token datasets and the live
  rollouts use, depth / validity / labels by nearest pixel, ``K`` rescaled.

Splits are by demo (80/10/10 of the file's demo order): a demo's frames never straddle splits.
:class:`MimicGenTrajectories` gives per-demo access (actions, proprio, frames in order) for policy datasets.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from dlp3d.core.data.families import MIMICGEN
from dlp3d.core.data.format import read_manifest
from dlp3d.core.data.registry import DatasetSpec, DatasetUnavailableError, data_root, register_dataset

from .frames.images import resize_nearest, rgb_to_model_input, scale_intrinsics
from .frames.store import FrameStore

__all__ = [
    "MimicGenVoxelFrames",
    "MimicGenRGBDFrames",
    "MimicGenTrajectories",
    "task_dir",
    "frames_dir",
    "demos_path",
    "generate_mimicgen",
]

_SPLITS = ("train", "val", "test")


def task_dir(root: str | os.PathLike | None, task: str) -> Path:
    return data_root(root) / "mimicgen" / task


def demos_path(root, task: str) -> Path:
    return task_dir(root, task) / "demos.hdf5"


def frames_dir(root, task: str) -> Path:
    return task_dir(root, task) / "frames"


def _open_store(root, task: str, frames: str | os.PathLike | None, crop: str | None = None) -> FrameStore:
    if crop is not None and frames is None:
        from .frames.refuse import crop_box

        crop_box(task, crop)  # a clear error for an unknown crop name
        d = task_dir(root, task) / f"frames-{crop}"
        if not (d / "manifest.json").exists():
            raise DatasetUnavailableError(
                f"no {crop!r} crop of the {task!r} frames under {d}: make it from the stored frames (no "
                f"rendering) with `dlp3d-eval data refuse --task {task} --crop {crop} "
                f"--root {data_root(root)}`"
            )
        return FrameStore(d)
    d = Path(frames) if frames is not None else frames_dir(root, task)
    if not (d / "manifest.json").exists():
        raise DatasetUnavailableError(
            f"no MimicGen frames for task {task!r} under {d}. Record demos and extract frames with "
            f"`dlp3d-eval data demos --task {task} --n 50 --root {data_root(root)}` then "
            f"`dlp3d-eval data frames --task {task} --root {data_root(root)}` (or point --hdf5 at an "
            "official "
            "MimicGen file)"
        )
    return FrameStore(d)


class _Frames(Dataset):
    def __init__(
        self,
        root,
        split: str,
        task: str,
        stride: int,
        frames_dir: str | os.PathLike | None,
        crop: str | None = None,
    ):
        if split not in _SPLITS:
            raise ValueError(f"split: expected one of {list(_SPLITS)}, got {split!r}")
        if int(stride) < 1:
            raise ValueError(f"stride: expected a positive integer, got {stride}")
        self.store = _open_store(root, task, frames_dir, crop)
        self.task, self.split, self.stride = task, split, int(stride)
        self.demos = self.store.split(split)
        if not self.demos:
            raise DatasetUnavailableError(
                f"{self.store.root}: split {split!r} holds no demos (extract more demos: 10 or more give "
                "non-empty "
                "val and test splits)"
            )
        idx = [(d, t) for d in self.demos for t in range(0, self.store.num_frames(d), self.stride)]
        self._index = idx
        self.source = self.store.manifest["source"]
        self.pmin, self.pmax = self.store.pmin, self.store.pmax

    def __len__(self) -> int:
        return len(self._index)

    @property
    def robot_label(self) -> int:
        """The robot's instance label, K + 1 for K task objects (the largest label any stored voxel has: the
        robot is in every frame)."""
        if not hasattr(self, "_robot_label"):
            d = self.demos[0]
            key = next(k for k in self.store.shard(d) if k.startswith("vox_"))
            self._robot_label = int(np.max(self.store.shard(d)[key]["labels"][:]))
        return self._robot_label

    @property
    def label_groups(self) -> dict[str, list[int]]:
        """Instance-label groups for per-label diagnostics: ``table`` (0: table and static scene), each task
        object (``object1`` … in the env's object order, e.g. stack's cube A and cube B) and ``robot``."""
        r = self.robot_label
        return {"table": [0], **{f"object{k}": [k] for k in range(1, r)}, "robot": [r]}

    def locate(self, index: int) -> tuple[str, int]:
        """``(demo, t)`` of sample ``index``."""
        if not 0 <= index < len(self._index):
            raise IndexError(
                f"index {index} out of range for split {self.split!r} of size {len(self._index)}"
            )
        return self._index[index]


class MimicGenVoxelFrames(_Frames):
    """Voxel frames: ``x [3, D, H, W]`` (channels="rgb") or ``[1, D, H, W]`` ("occ"), ``occ``, ``labels``,
    ``index`` (docs/ARCHITECTURE.md)."""

    def __init__(
        self,
        root,
        split,
        *,
        task="stack",
        resolution=64,
        channels="rgb",
        stride=1,
        frames_dir=None,
        crop=None,
    ):
        super().__init__(root, split, task, stride, frames_dir, crop)
        if channels not in ("rgb", "occ"):
            raise ValueError(f"channels: expected 'rgb' or 'occ', got {channels!r}")
        if int(resolution) not in self.store.resolutions:
            raise DatasetUnavailableError(
                f"{self.store.root}: no {resolution}^3 grids (stored: {self.store.resolutions}); extract "
                "them with "
                f"`dlp3d-eval data frames --task {task} --resolution {resolution} --overwrite`"
            )
        self.resolution, self.channels = int(resolution), channels

    def __getitem__(self, index: int) -> dict[str, Any]:
        demo, t = self.locate(index)
        v = self.store.voxels(demo, t, self.resolution)
        occ = torch.from_numpy(v["occ"])
        x = torch.from_numpy(v["rgb"]) if self.channels == "rgb" else occ.clone()
        return {"x": x, "occ": occ, "labels": torch.from_numpy(v["labels"]), "index": index}


class MimicGenRGBDFrames(_Frames):
    """RGB-D frames (docs/ARCHITECTURE.md RGB-D sample; ``camera="all"`` adds a leading ``V`` axis) at
    ``image_size`` × ``image_size`` (default: the capture size)."""

    def __init__(
        self, root, split, *, task="stack", camera="agentview", stride=1, frames_dir=None, image_size=None
    ):
        super().__init__(root, split, task, stride, frames_dir)
        if image_size is not None and (isinstance(image_size, bool) or int(image_size) <= 0):
            raise ValueError(f"image_size: expected a positive integer (pixels), got {image_size!r}")
        self.image_size = None if image_size is None else int(image_size)
        cams = self.store.cameras
        if camera in ("all", "each"):
            self.views = list(range(len(cams)))
        elif camera in cams:
            self.views = [cams.index(camera)]
        else:
            raise ValueError(f"camera: expected one of {cams + ['all', 'each']}, got {camera!r}")
        self.camera = camera
        self.near, self.far = self.store.near, self.store.far

    def __len__(self) -> int:
        return len(self._index) * (len(self.views) if self.camera == "each" else 1)

    def __getitem__(self, index: int) -> dict[str, Any]:
        if self.camera == "each":
            if not 0 <= index < len(self):
                raise IndexError(f"index {index} out of range for split {self.split!r} of size {len(self)}")
            frame, view = divmod(index, len(self.views))
            views = [view]
        else:
            frame, views = index, self.views
        demo, t = self.locate(frame)
        f = self.store.rgbd(demo, t, views)
        depth = torch.from_numpy(f["depth"])  # [V, H, W]
        seg = torch.from_numpy(f["seg"])
        K = torch.from_numpy(f["K"]).float()
        hw = tuple(depth.shape[-2:])
        if self.image_size is None:  # the capture size
            rgb = torch.from_numpy(f["rgb"]).permute(0, 3, 1, 2).float() / 255.0  # [V, 3, H, W]
        else:  # the model's size: the same preparation as the token datasets and the live rollouts
            s = self.image_size
            rgb = rgb_to_model_input(f["rgb"], s)  # [V, 3, S, S]
            depth, seg, K = resize_nearest(depth, s), resize_nearest(seg, s), scale_intrinsics(K, hw, s)
        depth = depth.unsqueeze(1)  # [V, 1, H, W]
        valid = torch.isfinite(depth) & (depth > 0)
        depth = torch.where(valid, depth, torch.zeros_like(depth))
        dn = ((depth - self.near) / (self.far - self.near)).clamp(0.0, 1.0)
        dn = torch.where(valid, dn, torch.ones_like(dn))
        out = {
            "x": torch.cat([rgb, dn], 1),
            "rgb": rgb,
            "depth": depth,
            "valid": valid,
            "labels": seg,
            "K": K,
            "T_wc": torch.from_numpy(f["T_wc"]).float(),
        }
        if self.camera != "all":
            out = {k: v[0] for k, v in out.items()}
        out.update(near=float(self.near), far=float(self.far), index=index)
        return out


class MimicGenTrajectories:
    """Per-demo access for policy datasets: ``len()`` demos of a split; ``[i]`` -> dict with ``demo``,
    ``actions [T, 7]`` and ``proprio [T, 10]`` float32 tensors; :meth:`voxels` / :meth:`iter_voxels` give the
    demo's frames in order (``[4, D, H, W]`` RGBO, the layout a voxel encoder takes: RGB + occupancy)."""

    def __init__(self, root=None, split="train", *, task="stack", frames_dir=None):
        if split not in _SPLITS + ("all",):
            raise ValueError(f"split: expected one of {list(_SPLITS) + ['all']}, got {split!r}")
        self.store = _open_store(root, task, frames_dir)
        self.task = task
        self.demos = self.store.demos if split == "all" else self.store.split(split)
        self.source = self.store.manifest["source"]

    def __len__(self) -> int:
        return len(self.demos)

    def __getitem__(self, i: int) -> dict[str, Any]:
        tr = self.store.trajectory(self.demos[i])
        return {
            "demo": tr["demo"],
            "actions": torch.from_numpy(np.ascontiguousarray(tr["actions"], dtype=np.float32)),
            "proprio": torch.from_numpy(np.ascontiguousarray(tr["proprio"], dtype=np.float32)),
            "frames": tr["frames"],
        }

    def voxels(self, i: int, t: int, resolution: int = 64) -> dict[str, torch.Tensor]:
        """Frame ``t`` of demo ``i``: ``rgbo [4, D, H, W]``, ``occ [1, D, H, W]``, ``labels [D, H, W]``."""
        v = self.store.voxels(self.demos[i], t, resolution)
        occ = torch.from_numpy(v["occ"])
        return {
            "rgbo": torch.cat([torch.from_numpy(v["rgb"]), occ], 0),
            "occ": occ,
            "labels": torch.from_numpy(v["labels"]),
        }

    def iter_voxels(self, i: int, resolution: int = 64, batch: int = 16):
        """Yields ``(t0, rgbo [b, 4, D, H, W])`` chunks of demo ``i``'s frames in order."""
        T = self.store.num_frames(self.demos[i])
        for t0 in range(0, T, batch):
            yield (
                t0,
                torch.stack([self.voxels(i, t, resolution)["rgbo"] for t in range(t0, min(T, t0 + batch))]),
            )


# ----------------------------------------------------------------------------------------------- registry
def _available(root: Path) -> bool:
    base = Path(root) / "mimicgen"
    return base.is_dir() and any(
        (p / "frames" / "manifest.json").exists() for p in base.iterdir() if p.is_dir()
    )


def generate_mimicgen(
    root,
    *,
    task: str = "stack",
    n: int = 50,
    seed: int = 0,
    resolutions=(64, 32),
    capture_size: int = 128,
    progress: bool = True,
    crops: tuple[str, ...] | list[str] = (),
) -> dict[str, Any]:
    """Scripted demos (if ``demos.hdf5`` is absent), then frame extraction for ``task`` under ``root``
    (resumed where it stopped), then each named workspace ``crops`` box re-fused from those frames into
    ``<task>/frames-<crop>`` (:func:`dlp3d.policy.frames.refuse.refuse_frames`; no rendering), which the
    datasets' ``crop`` load option reads. With ``crops`` and complete frames, the frames are kept as they
    are (whatever settings made them) and only the crops are made.

    ``capture_size`` is the cameras' image size (the RGB-D dataset ``mimicgen-rgbd`` is loaded resized from
    it). It is deliberately not called ``image_size``: the protocols hand every generator their preset's
    ``image_size`` for the synthetic RGB-D scenes (64 at cpu), which must not change the robot captures that
    every robot dataset, and the leaderboard rows, are made from."""
    from .demos.collect import collect_demos
    from .frames.extract import extract_frames
    from .frames.refuse import crop_box, refuse_frames

    out = {}
    dp = demos_path(root, task)
    if not dp.exists():
        out["demos"] = collect_demos(task, n, dp, seed=seed, progress=progress)
    fd = frames_dir(root, task)
    if crops and (fd / "manifest.json").exists() and read_manifest(fd).get("complete"):
        out["frames"] = {"out_dir": str(fd), "kept": True}  # only a crop is missing: the frames stay as made
    else:
        out["frames"] = extract_frames(
            dp, fd, resolutions=resolutions, image_size=capture_size, progress=progress
        )
    for crop in crops:
        pmin, pmax = crop_box(task, crop)
        out[f"frames-{crop}"] = refuse_frames(
            frames_dir(root, task), task_dir(root, task) / f"frames-{crop}", pmin, pmax, progress=progress
        )
    return out


_INSTRUCTIONS = (
    "scripted tasks (stack, stack_three, square, nut_assembly, pick_place): `dlp3d-eval data demos --task T` "
    "then `dlp3d-eval data frames --task T`; MimicGen-only tasks: download the official MimicGen HDF5 (core "
    "datasets, "
    "<task>_d0.hdf5), put it at <root>/mimicgen/<task>/demos.hdf5, install `mimicgen`, then "
    "`dlp3d-eval data frames --task <task>`"
)

register_dataset(
    DatasetSpec(
        name="mimicgen",
        kind="voxels",
        channels=3,
        load=lambda root, split, **o: MimicGenVoxelFrames(root, split, channels="rgb", **o),
        is_available=_available,
        generate=generate_mimicgen,
        instructions=_INSTRUCTIONS,
        summary="MimicGen task frames: agentview + sideview RGB-D fused and voxelised (RGB voxels)",
        tags=("robot", "mimicgen", "paper:MimicGen"),
        family=MIMICGEN,
    )
)
register_dataset(
    DatasetSpec(
        name="mimicgen-occ",
        kind="voxels",
        channels=1,
        load=lambda root, split, **o: MimicGenVoxelFrames(root, split, channels="occ", **o),
        is_available=_available,
        generate=generate_mimicgen,
        instructions=_INSTRUCTIONS,
        summary="MimicGen task frames as occupancy voxels",
        tags=("robot", "mimicgen", "paper:MimicGen"),
        family=MIMICGEN,
    )
)
register_dataset(
    DatasetSpec(
        name="mimicgen-rgbd",
        kind="rgbd",
        channels=4,
        load=lambda root, split, **o: MimicGenRGBDFrames(root, split, **o),
        is_available=_available,
        generate=generate_mimicgen,
        instructions=_INSTRUCTIONS,
        summary="MimicGen task frames as RGB-D images (agentview / sideview / both)",
        tags=("robot", "mimicgen", "paper:MimicGen"),
        resizable=True,
        family=MIMICGEN,
    )
)
