"""Re-fusing stored frames onto another workspace box: no simulator, no rendering.

An extraction (:mod:`.extract`) stores every frame's camera images, metric depth, segmentation and camera
matrices beside its voxel grids, so a different crop — e.g. a tighter box around the objects, where a 4 cm
cube is 4 voxels wide at 32³ instead of 2 — is a back-projection and voxelisation away. :func:`refuse_frames`
writes a new extraction directory in the same format: each shard is the source shard with its ``vox_*`` groups
recomputed on the new box (images, actions, states and proprio are copied unchanged), and the manifest records
the new box and where it came from (``refused_from``: source directory and manifest checksum). Resumable and
atomic like the extraction (a killed run continues after the last listed shard).

Named boxes per task (:data:`CROPS`) make the variant reachable by dataset option: the ``mimicgen`` datasets'
``crop`` option reads ``<task>/frames-<crop>/``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm.auto import tqdm

from dlp3d.core.data.format import read_manifest, write_manifest
from dlp3d.core.io import sha256_file

from ..envs.capture import CameraFrame
from .extract import VoxelShardWriter
from .fuse import fuse_capture
from .store import FrameStore

__all__ = ["CROPS", "crop_box", "refuse_frames"]

# name -> {task: (pmin, pmax)}, world frame, metres. "tight": 0.3 m per side over the cubes' start region
# (robosuite Stack places both cubes within ±0.08 m of the table centre; the box reaches 0.3 m above the table
# top, enough for a lifted cube), bottom face 1 cm below the table top as the default boxes.
CROPS: dict[str, dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]]] = {
    "tight": {
        "stack": ((-0.15, -0.15, 0.79), (0.15, 0.15, 1.09)),
        "stack_three": ((-0.15, -0.15, 0.79), (0.15, 0.15, 1.09)),
    },
}


def crop_box(task: str, crop: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The named crop's box for ``task``; a clear error listing what exists otherwise."""
    if crop not in CROPS:
        raise KeyError(f"unknown crop {crop!r}; named crops: {sorted(CROPS)}")
    if task not in CROPS[crop]:
        raise KeyError(f"crop {crop!r} has no box for task {task!r}; it has {sorted(CROPS[crop])}")
    return CROPS[crop][task]


def _refuse_shard(src: Path, dst: Path, pmin, pmax, resolutions) -> tuple[str, int]:
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.name}.", suffix=".tmp", dir=dst.parent)
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        with h5py.File(tmp, "r+") as h:
            cams = json.loads(h.attrs["cameras"])
            T = int(h.attrs["num_frames"])
            for k in [k for k in h if k.startswith("vox_")]:
                del h[k]
            K = np.asarray(h["K"])
            has_seg = "seg" in h
            vox = VoxelShardWriter(resolutions)
            for t in range(T):
                rgb, depth, T_wc = h["rgb"][t], h["depth"][t], h["T_wc"][t]
                seg = h["seg"][t] if has_seg else None
                frames = {
                    c: CameraFrame(name=c, rgb=rgb[v], depth=depth[v], K=K[v], T_wc=T_wc[v])
                    for v, c in enumerate(cams)
                }
                labels = {c: seg[v].astype(np.int64) for v, c in enumerate(cams)} if has_seg else None
                _, grids, n_pts, n_out = fuse_capture(frames, pmin, pmax, resolutions, labels)
                vox.add(grids, n_pts, n_out)
            vox.write(h)
        os.replace(tmp, dst)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return sha256_file(dst), T


def _refuse_shard_args(args: tuple) -> tuple[str, int]:
    return _refuse_shard(*args)


def refuse_frames(
    src_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    pmin,
    pmax,
    *,
    resolutions=None,
    progress: bool = True,
    workers: int = 1,
) -> dict[str, Any]:
    """Re-voxelises every frame of the extraction ``src_dir`` on the box ``[pmin, pmax)`` into ``out_dir``.

    ``resolutions`` default to the source's. ``workers`` > 1 re-fuses that many demo shards at once in
    separate processes (the work is per frame and CPU-bound); every shard is the same file whatever the
    count, and the manifest records the shards in the source's order, so the output is identical.
    Returns a summary (out_dir, demos, frames, seconds).
    """
    if int(workers) < 1:
        raise ValueError(f"workers: expected a count >= 1, got {workers}")
    store = FrameStore(src_dir)
    src_m = store.manifest
    pmin = np.asarray(pmin, dtype=np.float64)
    pmax = np.asarray(pmax, dtype=np.float64)
    if pmin.shape != (3,) or pmax.shape != (3,) or not np.all(pmax > pmin):
        raise ValueError(f"box: expected pmin < pmax, 3 numbers each, got {pmin.tolist()} / {pmax.tolist()}")
    resolutions = [int(r) for r in (resolutions or store.resolutions)]
    out = Path(out_dir)
    settings = {
        "refused_from": {"dir": str(Path(src_dir).resolve()), "manifest_sha256": src_m.get("checksum")},
        "workspace": {"pmin": pmin.tolist(), "pmax": pmax.tolist()},
        "resolutions": resolutions,
    }
    manifest = None
    if (out / "manifest.json").exists():
        manifest = read_manifest(out)
        if any(manifest.get(k) != v for k, v in settings.items()):
            raise ValueError(f"{out}: holds frames re-fused with other settings; use another directory")
    if manifest is None:
        manifest = {**{k: v for k, v in src_m.items() if k != "checksum"}, **settings, "shards": {}}
        manifest["complete"] = False
    names = list(src_m["shards"])
    todo = [n for n in names if n not in manifest["shards"]]
    bar = tqdm(total=len(todo), desc=f"re-fuse {store.task}", unit="demo", disable=not progress)
    t0, n_frames = time.perf_counter(), 0
    jobs = []
    for n in todo:
        rel = src_m["shards"][n]["file"]
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        jobs.append((n, rel, (store.root / rel, out / rel, pmin, pmax, resolutions)))
    with contextlib.ExitStack() as stack:
        if int(workers) > 1 and len(jobs) > 1:
            pool = stack.enter_context(
                ProcessPoolExecutor(max_workers=min(int(workers), len(jobs)), mp_context=get_context("spawn"))
            )
            done = pool.map(_refuse_shard_args, [a for _, _, a in jobs])
        else:
            done = map(_refuse_shard_args, [a for _, _, a in jobs])
        for (n, rel, _), (sha, T) in zip(jobs, done):  # in the source's order: one manifest for any count
            manifest["shards"][n] = {"file": rel, "sha256": sha, "frames": T}
            manifest["splits"] = {
                s: [d for d in v if d in manifest["shards"]] for s, v in src_m["splits"].items()
            }
            write_manifest(out, manifest)
            n_frames += T
            bar.update(1)
    bar.close()
    manifest["complete"] = len(manifest["shards"]) == len(names) and bool(src_m.get("complete", True))
    manifest["splits"] = src_m["splits"]
    write_manifest(out, manifest)
    return {
        "out_dir": str(out),
        "demos": len(manifest["shards"]),
        "frames": int(sum(v["frames"] for v in manifest["shards"].values())),
        "seconds": round(time.perf_counter() - t0, 1),
    }
