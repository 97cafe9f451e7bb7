"""Frame extraction: replay demonstrations' simulator states and store fused, voxelised frames.

For every demo of a robomimic/MimicGen HDF5 file (ours or official): build the task's env from the file's
``env_args`` (loading the demo's ``model_file`` when it differs from the env's model), then for every step
``t``: ``env.sim.set_state_from_flattened(states[t])`` + ``forward``, render both cameras' RGB-D (finite-depth
check), back-project, fuse, crop to the task box and voxelise (RGBO) at each requested resolution.

Output directory (one per extraction)::

    manifest.json          format_version, kind "mimicgen-frames", task, source (file, fingerprint, env_name,
                           kind scripted|official), resolutions, cameras, image size, workspace box, near/far,
                           shards {demo_N: {file, sha256, frames}}, splits {train, val, test: [demo names]},
                           complete, and its own checksum (dlp3d.core.data.format.write_manifest)
    shards/demo_N.h5       one HDF5 file per demo:
        actions  [T, A] float32          proprio [T, 10] float32     states [T, S] float64
        rgb      [T, V, H, W, 3] uint8   depth   [T, V, H, W] float32 (metric z-depth, m)
        seg      [T, V, H, W] int16      per-pixel instance labels (0 background, 1..K objects, K+1 robot)
        K        [V, 3, 3] float64       T_wc    [T, V, 4, 4] float64 (camera-to-world, OpenCV axes)
        vox_DxHxW/coords [N, 3] int16, rgb [N, 3] uint8, labels [N] int16, offsets [T + 1] int64
                         (frame t's occupied voxels are rows offsets[t]:offsets[t+1]; the sparse layout of
                         dlp3d.core.data.format, concatenated over frames)

Resumable and atomic: each shard is written to a temporary file and renamed, then the manifest is rewritten
(atomically) to list it; a killed extraction restarts after the last listed shard. A manifest made from a
different source file or with other settings is refused (pass ``overwrite=True``).
"""

from __future__ import annotations

import gc
import hashlib
import json
import os
import re
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from tqdm.auto import tqdm

from dlp3d.core.data.format import read_manifest, split_ids, write_manifest
from dlp3d.core.geometry.coords import grid_shape
from dlp3d.core.io import CorruptFileError, atomic_write, sha256_file

from ..demos.hdf5 import DemoFile
from ..envs import CAMERAS, make_env_from_args
from ..envs.make import apply_render_settings
from .fuse import frame_from_env, geom_instance_map

__all__ = [
    "FRAMES_FORMAT",
    "NEAR",
    "FAR",
    "extract_frames",
    "replay_demo",
    "file_fingerprint",
    "load_model_file",
    "vox_key",
]

FRAMES_FORMAT = "mimicgen-frames"
NEAR, FAR = 0.1, 3.0  # depth normalisation planes for the RGB-D datasets (metres)


def vox_key(resolution: int) -> str:
    D, H, W = grid_shape(resolution)
    return f"vox_{D}x{H}x{W}"


def file_fingerprint(path: str | os.PathLike, head_bytes: int = 16 << 20) -> str:
    """SHA-256 of the file size + its first 16 MiB (cheap identity for multi-GB official datasets)."""
    p = Path(path)
    h = hashlib.sha256(str(p.stat().st_size).encode())
    with open(p, "rb") as f:
        h.update(f.read(head_bytes))
    return h.hexdigest()


def _fix_asset_paths(xml: str) -> str:
    """Points absolute mesh/texture paths recorded on another machine at this machine's robosuite/mimicgen."""
    import robosuite

    roots = {"robosuite": os.path.dirname(robosuite.__file__)}
    try:
        import mimicgen

        roots["mimicgen"] = os.path.dirname(mimicgen.__file__)
    except Exception:  # noqa: BLE001 - mimicgen is optional
        pass

    def repl(m: re.Match) -> str:
        attr, path = m.group(1), m.group(2)
        if os.path.exists(path):
            return m.group(0)
        parts = path.replace("\\", "/").split("/")
        for pkg, root in roots.items():
            if pkg in parts:
                i = len(parts) - 1 - parts[::-1].index(pkg)
                return f'{attr}="{os.path.join(root, *parts[i + 1 :])}"'
        return m.group(0)

    return re.sub(r'(file)="([^"]+)"', repl, xml)


def _canonical_xml(xml: str) -> str:
    """The model XML without render-quality settings (those do not change the scene)."""
    return re.sub(r"\s*<quality[^>]*/>", "", xml)


def load_model_file(env, xml: str) -> bool:
    """Loads a demo's MuJoCo XML into ``env`` if it differs from the env's model; True if reloaded."""
    if not xml:
        return False
    current = getattr(env, "_dlp3d_xml", None)
    if current is None or current[0] is not env.sim.model:
        current = (env.sim.model, _canonical_xml(env.sim.model.get_xml()))
        env._dlp3d_xml = current
    if _canonical_xml(xml) == current[1]:
        return False
    env.reset_from_xml_string(_fix_asset_paths(xml))
    gc.collect()  # free the old render context now, not in the middle of rendering with the new one
    apply_render_settings(env)
    env._dlp3d_geom_map = geom_instance_map(env)
    return True


def replay_demo(env, demo, resolutions=(64,), with_labels: bool = True, progress=None):
    """Yields ``(t, LiveFrame)`` for each step of ``demo`` by setting the recorded simulator states."""
    load_model_file(env, demo.model_file)
    for t in range(len(demo)):
        env.sim.set_state_from_flattened(demo.states[t])
        env.sim.forward()
        yield t, frame_from_env(env, resolutions, with_labels=with_labels)
        if progress is not None:
            progress.update(1)


def _write_shard(path: Path, demo, frames: list, resolutions, cameras) -> str:
    T = len(frames)
    V = len(cameras)
    first = frames[0].cameras[cameras[0]]
    H, W = first.depth.shape
    with atomic_write(path) as f, h5py.File(f, "w") as h:
        h.attrs["format"] = FRAMES_FORMAT
        h.attrs["demo"] = demo.name
        h.attrs["num_frames"] = T
        h.attrs["cameras"] = json.dumps(list(cameras))
        h.create_dataset("actions", data=np.asarray(demo.actions, dtype=np.float32))
        h.create_dataset("states", data=np.asarray(demo.states, dtype=np.float64), compression="gzip")
        h.create_dataset("proprio", data=np.stack([fr.proprio for fr in frames]).astype(np.float32))
        rgb = np.stack([np.stack([fr.cameras[c].rgb for c in cameras]) for fr in frames])
        depth = np.stack([np.stack([fr.cameras[c].depth for c in cameras]) for fr in frames])
        h.create_dataset("rgb", data=rgb, chunks=(1, V, H, W, 3), compression="gzip", compression_opts=4)
        h.create_dataset("depth", data=depth, chunks=(1, V, H, W), compression="gzip", compression_opts=4)
        if frames[0].labels is not None:
            seg = np.stack([np.stack([fr.labels[c] for c in cameras]) for fr in frames]).astype(np.int16)
            h.create_dataset("seg", data=seg, chunks=(1, V, H, W), compression="gzip", compression_opts=4)
        h.create_dataset("K", data=np.stack([first_cam.K for first_cam in frames[0].cameras.values()]))
        h.create_dataset(
            "T_wc", data=np.stack([np.stack([fr.cameras[c].T_wc for c in cameras]) for fr in frames])
        )
        vox = VoxelShardWriter(resolutions)
        for fr in frames:
            vox.add(fr.grids, fr.n_points, fr.n_outside)
        vox.write(h)
    return sha256_file(path)


class VoxelShardWriter:
    """Collects frames' voxel grids in order and writes a shard's ``vox_DxHxW`` groups (the sparse layout of
    the module docstring); used by the extraction and by re-fusing onto another box."""

    def __init__(self, resolutions):
        self.resolutions = [int(r) for r in resolutions]
        self._acc = {
            r: {"coords": [], "rgb": [], "labels": [], "offsets": [0], "stats": []} for r in self.resolutions
        }

    def add(self, grids: dict, n_points: int, n_outside: int) -> None:
        """One frame: ``grids {resolution: VoxelGrid}`` and its fused / outside-the-box point counts."""
        for r in self.resolutions:
            vg, acc = grids[r], self._acc[r]
            idx = vg.occupied_indices()
            acc["coords"].append(idx.astype(np.int16))
            acc["rgb"].append(np.clip(np.rint(vg.grid[:3, idx[:, 0], idx[:, 1], idx[:, 2]].T * 255), 0, 255))
            lab = vg.labels[idx[:, 0], idx[:, 1], idx[:, 2]] if vg.labels is not None else np.zeros(len(idx))
            acc["labels"].append(lab.astype(np.int16))
            acc["offsets"].append(acc["offsets"][-1] + len(idx))
            acc["stats"].append([n_points, n_outside, vg.n_occupied])

    def write(self, h: h5py.File) -> None:
        for r, acc in self._acc.items():
            g = h.create_group(vox_key(r))
            g.attrs["shape"] = list(grid_shape(r))
            g.create_dataset("coords", data=np.concatenate(acc["coords"]), compression="gzip")
            g.create_dataset("rgb", data=np.concatenate(acc["rgb"]).astype(np.uint8), compression="gzip")
            g.create_dataset("labels", data=np.concatenate(acc["labels"]), compression="gzip")
            g.create_dataset("offsets", data=np.asarray(acc["offsets"], dtype=np.int64))
            g.create_dataset("stats", data=np.asarray(acc["stats"], dtype=np.int64))


def _settings(src: Path, task: str, env_name: str, resolutions, image_size, source_kind: str, box) -> dict:
    return {
        "source": {
            "file": str(src.resolve()),
            "fingerprint": file_fingerprint(src),
            "env_name": env_name,
            "kind": source_kind,
        },
        "task": task,
        "resolutions": [int(r) for r in resolutions],
        "image_size": list(image_size),
        "cameras": list(CAMERAS),
        "workspace": {"pmin": [float(v) for v in box[0]], "pmax": [float(v) for v in box[1]]},
        "near": NEAR,
        "far": FAR,
    }


def extract_frames(
    hdf5: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    resolutions=(64, 32),
    image_size: int | tuple[int, int] = 128,
    max_demos: int | None = None,
    with_labels: bool = True,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Extracts voxel + RGB-D frames of every demo in ``hdf5`` into ``out_dir`` (see the module docstring).

    Args:
        hdf5: robomimic-layout demonstrations (``dlp3d-eval data demos`` output or an official MimicGen file).
        out_dir: extraction directory (created; resumed if it holds a matching partial extraction).
        resolutions: voxel grid resolutions, e.g. ``(64, 32)`` (the paper's 64³ and the cpu preset's 32³).
        image_size: camera image size ``N`` or ``(H, W)``.
        max_demos: extract only the first ``max_demos`` demos (by number).
        with_labels: render segmentation for instance labels.
        overwrite: discard an existing extraction with other settings instead of refusing.

    Returns:
        summary dict: out_dir, demos, frames, seconds_per_frame (this run), resumed (demos skipped).
    """
    src, out = Path(hdf5), Path(out_dir)
    size = (image_size, image_size) if isinstance(image_size, int) else tuple(int(v) for v in image_size)
    resolutions = [int(r) for r in resolutions]
    if not resolutions or min(resolutions) < 1:
        raise ValueError(f"resolutions: expected positive grid sizes, got {resolutions}")
    with DemoFile(src) as df:
        names = df.names[:max_demos] if max_demos else list(df.names)
        env = make_env_from_args(df.env_args, render_cameras=True, image_size=size)
        spec = env.dlp3d_task
        summary_attr = df.attrs.get("dlp3d_summary")
        source_kind = "scripted" if summary_attr is not None else "official"
        settings = _settings(
            src, spec.name, df.env_args["env_name"], resolutions, size, source_kind, (spec.pmin, spec.pmax)
        )
        manifest = _open_manifest(out, settings, overwrite)
        done = manifest["shards"]
        todo = [n for n in names if n not in done or not (out / done[n]["file"]).exists()]
        total = sum(df.num_samples(n) for n in todo)
        bar = tqdm(total=total, desc=f"frames {spec.name}", unit="frame", disable=not progress)
        t0, n_frames = time.perf_counter(), 0
        for name in todo:
            demo = df.load(name)
            frames = [fr for _, fr in replay_demo(env, demo, resolutions, with_labels, bar)]
            rel = f"shards/{name}.h5"
            sha = _write_shard(out / rel, demo, frames, resolutions, list(CAMERAS))
            done[name] = {"file": rel, "sha256": sha, "frames": len(frames)}
            n_frames += len(frames)
            _save_manifest(out, manifest, names)
        bar.close()
        env.close()
    manifest["complete"] = all(n in done for n in names)
    _save_manifest(out, manifest, names)
    dt = time.perf_counter() - t0
    return {
        "out_dir": str(out),
        "demos": len(done),
        "frames": int(sum(v["frames"] for v in done.values())),
        "extracted_now": n_frames,
        "resumed": len(names) - len(todo),
        "seconds_per_frame": dt / n_frames if n_frames else float("nan"),
    }


def _open_manifest(out: Path, settings: dict, overwrite: bool) -> dict:
    mpath = out / "manifest.json"
    if mpath.exists():
        try:
            m = read_manifest(out)
        except CorruptFileError:
            if not overwrite:
                raise
            m = None
        if m is not None:
            same = all(m.get(k) == v for k, v in settings.items())
            if same:
                return m
            if not overwrite:
                diff = [k for k, v in settings.items() if m.get(k) != v]
                raise ValueError(
                    f"{out}: holds an extraction with other settings ({', '.join(diff)}); use another output "
                    "directory or overwrite=True (--overwrite)"
                )
    return {
        "kind": FRAMES_FORMAT,
        **settings,
        "shards": {},
        "complete": False,
        "splits": {"train": [], "val": [], "test": []},
    }


def _save_manifest(out: Path, manifest: dict, names: list[str]) -> None:
    """Splits by demo (80/10/10 of the file's demo order, never mixing a demo's frames across splits)."""
    ids = split_ids(len(names))
    order = {f"{i:06d}": n for i, n in enumerate(names)}
    manifest["splits"] = {s: [order[i] for i in v if order[i] in manifest["shards"]] for s, v in ids.items()}
    write_manifest(out, manifest)
