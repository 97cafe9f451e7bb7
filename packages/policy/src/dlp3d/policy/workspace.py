"""The workspace box a voxel representation works on: one property for its training data, its token
trajectories and the live rollout's fused frames.

A 3D representation is trained on voxel grids of one box (the task's :class:`~dlp3d.policy.envs.TaskSpec`
box, or a named crop of :data:`dlp3d.policy.frames.refuse.CROPS`, e.g. ``tight`` for stack: 0.3 m per side,
a 4 cm cube 4 voxels wide at 32³ instead of 2). Its positions ``z_p`` are normalised coordinates *of that
box*, so the frames it encodes at policy time — the demos' frames for the training tokens and the live
frames of every rollout step — must be fused onto the same box. The box is read from the representation's
run config (the config its checkpoint was trained with, :func:`box_of_run_config`), never assumed:

- ``data.options.crop`` set: the named crop's box for the config's task;
- else ``data.options.frames_dir`` set: the workspace that frame extraction's manifest records;
- else the task's own box (the extraction default, ``<task>/frames``).

A run config on anything but the MimicGen voxel frames (``mimicgen`` / ``mimicgen-occ``) has no robot
workspace and is refused with a clear error.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "Workspace",
    "task_workspace",
    "box_of_run_config",
    "workspace_of_checkpoint",
    "VOXEL_FRAME_DATASETS",
    "frames_subdir",
]

#: the registered datasets of fused robot voxel frames (dlp3d.policy.data)
VOXEL_FRAME_DATASETS = ("mimicgen", "mimicgen-occ")


@dataclass(frozen=True)
class Workspace:
    """A workspace box: ``pmin``, ``pmax`` (x, y, z) in world metres and the crop name it came from
    (``None``: the task's own box; ``""``: an unnamed box read from a frame extraction)."""

    task: str
    pmin: tuple[float, float, float]
    pmax: tuple[float, float, float]
    crop: str | None = None

    def same_box(self, pmin, pmax, atol: float = 1e-9) -> bool:
        """Whether ``[pmin, pmax]`` is this box (to ``atol`` metres)."""
        return bool(
            np.allclose(np.asarray(pmin, float), self.pmin, atol=atol)
            and np.allclose(np.asarray(pmax, float), self.pmax, atol=atol)
        )

    def describe(self) -> str:
        name = f"crop {self.crop!r}" if self.crop else ("task box" if self.crop is None else "box")
        return f"{self.task} {name} {list(self.pmin)} .. {list(self.pmax)}"

    def to_dict(self) -> dict:
        return {"task": self.task, "crop": self.crop, "pmin": list(self.pmin), "pmax": list(self.pmax)}


def _box(pmin, pmax) -> tuple[tuple[float, ...], tuple[float, ...]]:
    return tuple(float(v) for v in pmin), tuple(float(v) for v in pmax)


def task_workspace(task: str, crop: str | None = None) -> Workspace:
    """The task's box (``crop=None``) or its named crop's box (a clear error for an unknown name)."""
    from .envs.tasks import get_task

    if crop is None:
        spec = get_task(task)
        return Workspace(spec.name, *_box(spec.pmin, spec.pmax), None)
    from .frames.refuse import crop_box

    return Workspace(task, *_box(*crop_box(task, crop)), crop)


def frames_subdir(ws: Workspace) -> str:
    """Directory name, under ``<data root>/mimicgen/<task>/``, of the frames fused onto ``ws`` (the layout the
    ``mimicgen`` datasets' ``crop`` option reads): ``frames`` or ``frames-<crop>``."""
    if ws.crop is None:
        return "frames"
    if not ws.crop:
        raise ValueError(
            f"{ws.describe()}: an unnamed box has no frames directory; add it to "
            "dlp3d.policy.frames.refuse.CROPS under a name"
        )
    return f"frames-{ws.crop}"


def _default_task() -> str:
    from .data import MimicGenVoxelFrames

    return str(inspect.signature(MimicGenVoxelFrames.__init__).parameters["task"].default)


def box_of_run_config(run_cfg, where: str = "the representation") -> Workspace:
    """The box a representation trained with ``run_cfg`` (a :class:`dlp3d.core.train.config.RunConfig`)
    saw (rules in the module docstring). ``where`` names it in errors (e.g. its checkpoint path)."""
    data = run_cfg.data
    if data.dataset not in VOXEL_FRAME_DATASETS:
        raise ValueError(
            f"{where} was trained on dataset {data.dataset!r}, not on robot voxel frames "
            f"({', '.join(VOXEL_FRAME_DATASETS)}): it has no robot workspace box to fuse live frames into"
        )
    opts = dict(data.options or {})
    task = str(opts.get("task") or _default_task())
    crop, frames = opts.get("crop"), opts.get("frames_dir")
    if crop:
        ws = task_workspace(task, str(crop))
        if frames:
            _check_frames_box(ws, Path(frames), where)
        return ws
    if frames:
        from .frames.store import FrameStore

        try:
            store = FrameStore(frames, verify=False)
        except FileNotFoundError as e:
            raise ValueError(
                f"{where}: trained on the frames in {frames}, which are not readable here ({e}); the box "
                "its positions are normalised to is recorded only there"
            ) from e
        tb = task_workspace(task)
        if tb.same_box(store.pmin, store.pmax):
            return tb
        for name in _crop_names(task):
            cw = task_workspace(task, name)
            if cw.same_box(store.pmin, store.pmax):
                return cw
        return Workspace(task, *_box(store.pmin, store.pmax), "")
    return task_workspace(task)


def _crop_names(task: str) -> list[str]:
    from .frames.refuse import CROPS

    return [n for n, boxes in CROPS.items() if task in boxes]


def _check_frames_box(ws: Workspace, frames: Path, where: str) -> None:
    from .frames.store import FrameStore

    if not (frames / "manifest.json").exists():
        return  # recorded for provenance only; the crop name decides
    st = FrameStore(frames, verify=False)
    if not ws.same_box(st.pmin, st.pmax):
        raise ValueError(
            f"{where}: its config names {ws.describe()} but its frames {frames} are fused onto "
            f"{st.pmin.tolist()} .. {st.pmax.tolist()}"
        )


def workspace_of_checkpoint(path) -> Workspace:
    """:func:`box_of_run_config` of the run config a representation checkpoint (a ``step_*`` directory or a
    run folder) was trained with, read from its ``config.json`` (the weights are not loaded)."""
    from dlp3d.core.io import read_json
    from dlp3d.core.train.checkpoint import CONFIG_FILE, resolve_checkpoint
    from dlp3d.core.train.config import RunConfig

    step = resolve_checkpoint(path)
    meta = read_json(step / CONFIG_FILE)
    if "run_config" not in meta:
        raise ValueError(
            f"{step}: its {CONFIG_FILE} records no run config (not a dlp3d training checkpoint?)"
        )
    return box_of_run_config(RunConfig.from_dict(meta["run_config"]), where=f"representation {path}")
