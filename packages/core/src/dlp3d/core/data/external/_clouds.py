"""Writing point-cloud voxel datasets (``ply/`` + ``vox_DxHxW/`` + manifest, docs/DATA_FORMAT.md) from scene
clouds, shared by the external builders; and adding resolutions later from the stored PLY files.

A scene is voxelised on the dataset's fixed box, or on its own box (``bounds`` per scene, recorded in the
manifest's ``scene_bounds`` so that a later resolution uses the same box).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ...geometry import PointCloud, read_ply, voxelize, write_ply
from ...io import CorruptFileError, sha256_file
from ..format import (
    grid_dir_name,
    grid_key,
    read_manifest,
    read_voxel_sample,
    sample_id,
    write_manifest,
    write_voxel_sample,
)
from ..synthetic.common import progress_bar

__all__ = ["SceneCloud", "write_cloud_dataset", "add_cloud_resolutions", "round_cloud"]

Bounds = tuple[list[float], list[float]]


class SceneCloud:
    """One scene: its coloured, labelled cloud, its metadata and (optionally) its own voxelisation box."""

    def __init__(self, cloud: PointCloud, meta: dict[str, Any], bounds: Bounds | None = None):
        self.cloud, self.meta, self.bounds = cloud, meta, bounds


def round_cloud(points: np.ndarray, colors: np.ndarray, labels: np.ndarray) -> PointCloud:
    """The cloud at the stored precision (float32 points, uint8 colours), so re-voxelising the PLY later gives
    the identical grid."""
    c = np.asarray(colors)
    c8 = c if c.dtype == np.uint8 else np.clip(np.rint(c * 255), 0, 255).astype(np.uint8)
    return PointCloud(np.asarray(points, dtype=np.float32), c8, np.asarray(labels, dtype=np.int64))


def _grid_entry(res: int, pmin, pmax, files: dict[str, str], has_rgb: bool = True) -> dict[str, Any]:
    size = (np.asarray(pmax, dtype=np.float64) - np.asarray(pmin, dtype=np.float64)) / res
    return {
        "dir": grid_dir_name(res),
        "shape": [res] * 3,
        "voxel_size": size.tolist(),
        "has_rgb": has_rgb,
        "files": files,
    }


def _write_grid(out: Path, sid: str, cloud: PointCloud, res: int, pmin, pmax, meta) -> str:
    g = voxelize(
        cloud, pmin=pmin, pmax=pmax, resolution=res, mode="rgb" if cloud.colors is not None else "occ"
    )
    return write_voxel_sample(out / grid_dir_name(res) / f"{sid}.npz", g, source=f"ply/{sid}.ply", meta=meta)


def write_cloud_dataset(
    out: Path,
    *,
    name: str,
    generator: dict[str, Any],
    scenes: Iterable[SceneCloud],
    count: int,
    resolutions: list[int],
    workspace: Bounds,
    splits: dict[str, list[str]],
    labels: str,
    extra: dict[str, Any] | None = None,
    desc: str | None = None,
    progress: bool = True,
    has_rgb: bool = True,
) -> Path:
    """Writes every scene's PLY and grids, then the manifest. ``scenes`` yields ``count`` scenes in order.

    ``has_rgb=False``: the clouds carry no colours and the grids store occupancy only."""
    res_list = sorted({int(r) for r in resolutions})
    if not res_list or res_list[0] < 1:
        raise ValueError(f"resolutions: need positive grid sizes, got {resolutions}")
    ply_files: dict[str, str] = {}
    grid_files: dict[int, dict[str, str]] = {r: {} for r in res_list}
    n_objects: list[int] = []
    scene_bounds: dict[str, list[list[float]]] = {}
    i = -1
    with progress_bar(count, desc or name, progress) as bar:
        for i, sc in enumerate(scenes):
            sid = sample_id(i)
            lo, hi = sc.bounds if sc.bounds is not None else workspace
            if sc.bounds is not None:
                scene_bounds[sid] = [list(map(float, lo)), list(map(float, hi))]
            ply = write_ply(out / "ply" / f"{sid}.ply", sc.cloud)
            ply_files[f"{sid}.ply"] = sha256_file(ply)
            for r in res_list:
                grid_files[r][f"{sid}.npz"] = _write_grid(out, sid, sc.cloud, r, lo, hi, sc.meta)
            n_objects.append(int(sc.meta.get("n_objects", 0)))
            bar.update(1)
    if i + 1 != count:
        raise RuntimeError(f"{name}: expected {count} scenes, the builder produced {i + 1}")
    manifest = {
        "kind": "voxels",
        "name": name,
        "generator": generator,
        "count": count,
        "counts": {k: len(v) for k, v in splits.items()},
        "splits": splits,
        "workspace": {"pmin": list(map(float, workspace[0])), "pmax": list(map(float, workspace[1]))},
        "labels": labels,
        "n_objects": n_objects,
        "sources": {
            "dir": "ply",
            "format": "ply (x, y, z float32; "
            + ("red, green, blue uchar; " if has_rgb else "")
            + "label int32)",
            "files": ply_files,
        },
        "grids": {grid_key(r): _grid_entry(r, *workspace, grid_files[r], has_rgb) for r in res_list},
        **({"scene_bounds": scene_bounds} if scene_bounds else {}),
        **(extra or {}),
    }
    write_manifest(out, manifest)
    return out


def add_cloud_resolutions(
    dataset_dir: str | Path, resolutions: list[int], *, progress: bool = True, check: Callable | None = None
) -> Path:
    """Adds grids at ``resolutions`` to a dataset of :func:`write_cloud_dataset`, re-voxelising its PLY
    files on the same boxes (identical bytes to grids made at build time)."""
    out = Path(dataset_dir)
    m = read_manifest(out)
    todo = sorted({int(r) for r in resolutions if grid_key(int(r)) not in m["grids"]})
    if not todo:
        return out
    ws = (m["workspace"]["pmin"], m["workspace"]["pmax"])
    sb = m.get("scene_bounds", {})
    files: dict[int, dict[str, str]] = {r: {} for r in todo}
    any_grid = next(iter(m["grids"].values()))
    with progress_bar(len(m["sources"]["files"]), f"{m['name']} voxelise {todo}", progress) as bar:
        for fname, sha in sorted(m["sources"]["files"].items()):
            sid = Path(fname).stem
            p = out / m["sources"]["dir"] / fname
            if sha256_file(p) != sha:
                raise CorruptFileError(
                    p,
                    "SHA-256 does not match the dataset manifest",
                    "delete the dataset directory and rebuild it",
                )
            cloud = read_ply(p)
            old = read_voxel_sample(
                out / any_grid["dir"] / f"{sid}.npz", expected_sha256=any_grid["files"][f"{sid}.npz"]
            )
            keep = {
                k: v
                for k, v in old.meta.items()
                if k
                not in (
                    "format_version",
                    "kind",
                    "source",
                    "bounds",
                    "voxel_size",
                    "grid_shape",
                    "n_points",
                    "n_nonfinite",
                    "n_outside",
                    "n_occupied",
                )
            }
            lo, hi = sb.get(sid, ws)
            for r in todo:
                files[r][f"{sid}.npz"] = _write_grid(out, sid, cloud, r, lo, hi, keep)
            bar.update(1)
    grids = dict(m["grids"])
    for r in todo:
        grids[grid_key(r)] = _grid_entry(r, *ws, files[r], bool(any_grid.get("has_rgb", True)))
    write_manifest(
        out, {**{k: v for k, v in m.items() if k not in ("checksum", "format_version")}, "grids": grids}
    )
    return out
