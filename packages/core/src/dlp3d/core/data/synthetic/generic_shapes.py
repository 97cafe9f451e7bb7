"""``generic-shapes``: coloured tabletop point-cloud scenes of primitives, voxelised on a fixed workspace.

Per scene ``i`` (random generator seeded with ``(seed, i)``): a :class:`~.shapes.Scene` (3-7 primitives on a
0.8 x 0.6 m table), its coloured, labelled surface point cloud (table grid at 7.5 mm, 2000-6000 points per
object, 2 mm noise) written to ``ply/<id>.ply``, and one sparse voxel grid per requested resolution in
``vox_DxHxW/<id>.npz`` (mean RGB per voxel, occupancy, majority-vote instance labels).

Workspace box (fixed for every scene; voxels are not cubic):
``pmin = (-0.41, -0.31, -0.01)``, ``pmax = (0.41, 0.31, 0.19)`` metres — the table (x in [-0.4, 0.4],
y in [-0.3, 0.3], top at z = 0) plus a margin for the noise, and up to 19 cm height (the tallest object is
12 cm x 1.3 = 15.6 cm). At 64^3 a voxel is 12.8 x 9.7 x 3.1 mm. Points outside the box (a few noisy table-edge
points) are dropped and counted in the sample metadata.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...config import Config, doc
from ...geometry import PointCloud, read_ply, voxelize, write_ply
from ..format import (
    grid_dir_name,
    grid_key,
    read_manifest,
    sample_id,
    split_ids,
    write_manifest,
    write_voxel_sample,
)
from .common import existing_manifest, progress_bar, run_scenes, scene_rng
from .shapes import SceneConfig, sample_scene, scene_point_cloud

__all__ = [
    "NAME",
    "WORKSPACE_PMIN",
    "WORKSPACE_PMAX",
    "GenericShapesConfig",
    "generate_generic_shapes",
    "add_resolutions",
    "make_scene_cloud",
]

NAME = "generic-shapes"
WORKSPACE_PMIN = (-0.41, -0.31, -0.01)
WORKSPACE_PMAX = (0.41, 0.31, 0.19)


@dataclass
class GenericShapesConfig(Config):
    """What ``dlp3d-eval data generic-shapes`` generates."""

    count: int = doc(1000, "number of scenes (the paper uses about 40 000)")
    seed: int = doc(0, "generator seed; scene i uses the random stream (seed, i)")
    resolutions: list[int] = doc(lambda: [64], "voxel grid resolutions N (N^3 grids) to write", factory=True)
    scene: SceneConfig = doc(SceneConfig, "scene layout (objects, table, sampling, noise)", factory=True)
    pmin: list[float] = doc(lambda: list(WORKSPACE_PMIN), "workspace box minimum (x, y, z), m", factory=True)
    pmax: list[float] = doc(lambda: list(WORKSPACE_PMAX), "workspace box maximum (x, y, z), m", factory=True)

    def generator_block(self) -> dict[str, Any]:
        """What identifies the scenes (everything but the count and the resolutions)."""
        return {
            "name": NAME,
            "seed": self.seed,
            "scene": self.scene.to_dict(),
            "pmin": self.pmin,
            "pmax": self.pmax,
        }


def make_scene_cloud(cfg: GenericShapesConfig, index: int) -> tuple[PointCloud, dict[str, Any]]:
    """Scene ``index``'s point cloud as stored (float32 points, uint8 colours, int labels) and its metadata
    (``scene_id``, ``n_objects``, ``objects`` (shape, size, scale, yaw, position, colour, label),
    ``table_color``)."""
    rng = scene_rng(cfg.seed, index)
    scene = sample_scene(rng, cfg.scene)
    p, c, lab = scene_point_cloud(scene, cfg.scene, rng)
    # round to the stored precision so that re-voxelising the PLY later gives the identical grid
    cloud = PointCloud(p.astype(np.float32), np.clip(np.rint(c * 255), 0, 255).astype(np.uint8), lab)
    meta = {
        "scene_id": sample_id(index),
        "n_objects": len(scene.objects),
        "objects": [o.describe() for o in scene.objects],
        "table_color": [round(float(v), 6) for v in scene.table_color],
    }
    return cloud, meta


def _write_grid(out: Path, cloud: PointCloud, res: int, cfg: GenericShapesConfig, index: int, meta) -> str:
    g = voxelize(cloud, pmin=cfg.pmin, pmax=cfg.pmax, resolution=res, mode="rgb")
    sid = sample_id(index)
    return write_voxel_sample(out / grid_dir_name(res) / f"{sid}.npz", g, source=f"ply/{sid}.ply", meta=meta)


def _grid_entry(res: int, cfg: GenericShapesConfig, files: dict[str, str]) -> dict[str, Any]:
    size = (np.asarray(cfg.pmax) - np.asarray(cfg.pmin)) / res
    return {
        "dir": grid_dir_name(res),
        "shape": [res] * 3,
        "voxel_size": size.tolist(),
        "has_rgb": True,
        "files": files,
    }


def generate_generic_shapes(
    dataset_dir: str | os.PathLike,
    cfg: GenericShapesConfig | None = None,
    *,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> Path:
    """Generates (or completes) a ``generic-shapes`` dataset in ``dataset_dir``; returns the directory.

    If the directory already holds the same scenes (same seed, scene config, workspace and count), only the
    missing resolutions are added, by re-voxelising the stored PLY files. ``workers > 1`` generates scenes in
    that many processes (identical output).
    """
    cfg = cfg or GenericShapesConfig()
    cfg.scene.validate()
    if cfg.count < 1:
        raise ValueError(f"count: need at least one scene, got {cfg.count}")
    if not cfg.resolutions or min(cfg.resolutions) < 1:
        raise ValueError(f"resolutions: need positive grid sizes, got {cfg.resolutions}")
    out = Path(dataset_dir)
    gen = cfg.generator_block()
    m = existing_manifest(out, gen, overwrite)
    if m is not None and m["count"] == cfg.count:
        return add_resolutions(out, cfg.resolutions, progress=progress)
    res_list = sorted(set(int(r) for r in cfg.resolutions))
    ply_files: dict[str, str] = {}
    grid_files: dict[int, dict[str, str]] = {r: {} for r in res_list}
    n_objects: list[int] = []
    job = functools.partial(_generate_scenes, out=out, cfg=cfg, res_list=res_list)
    for i, (ply_sha, grid_sha, k) in enumerate(
        run_scenes(job, cfg.count, workers=workers, desc=NAME, progress=progress)
    ):
        sid = sample_id(i)
        ply_files[f"{sid}.ply"] = ply_sha
        for r in res_list:
            grid_files[r][f"{sid}.npz"] = grid_sha[r]
        n_objects.append(k)
    splits = split_ids(cfg.count)
    manifest = {
        "kind": "voxels",
        "name": NAME,
        "generator": gen,
        "count": cfg.count,
        "counts": {k: len(v) for k, v in splits.items()},
        "splits": splits,
        "workspace": {"pmin": list(cfg.pmin), "pmax": list(cfg.pmax)},
        "labels": "-1 empty, 0 table, k >= 1 object k (placement order)",
        "n_objects": n_objects,
        "sources": {
            "dir": "ply",
            "format": "ply (x, y, z float32; red, green, blue uchar; label int32)",
            "files": ply_files,
        },
        "grids": {grid_key(r): _grid_entry(r, cfg, grid_files[r]) for r in res_list},
    }
    write_manifest(out, manifest)
    return out


def _generate_scenes(
    indices: list[int], on_done, *, out: Path, cfg: GenericShapesConfig, res_list: list[int]
) -> list[tuple[str, dict[int, str], int]]:
    """Writes the PLY and grids of scenes ``indices``.

    Returns per scene ``(ply sha256, {resolution: grid sha256}, n_objects)``.
    """
    results = []
    for i in indices:
        cloud, meta = make_scene_cloud(cfg, i)
        sid = sample_id(i)
        ply = write_ply(out / "ply" / f"{sid}.ply", cloud)
        grids = {r: _write_grid(out, cloud, r, cfg, i, meta) for r in res_list}
        results.append((_sha(ply), grids, int(meta["n_objects"])))
        if on_done is not None:
            on_done()
    return results


def _sha(path: Path) -> str:
    from ...io import sha256_file

    return sha256_file(path)


def add_resolutions(dataset_dir: str | os.PathLike, resolutions: list[int], *, progress: bool = True) -> Path:
    """Adds voxel grids at ``resolutions`` to an existing ``generic-shapes`` dataset from its PLY files."""
    out = Path(dataset_dir)
    m = read_manifest(out)
    if m.get("name") != NAME:
        raise ValueError(f"{out}: not a {NAME} dataset (name={m.get('name')!r})")
    gen = m["generator"]
    cfg = GenericShapesConfig(
        count=m["count"],
        seed=gen["seed"],
        scene=SceneConfig.from_dict(gen["scene"]),
        pmin=gen["pmin"],
        pmax=gen["pmax"],
    )
    todo = sorted({int(r) for r in resolutions if grid_key(int(r)) not in m["grids"]})
    if not todo:
        return out
    files: dict[int, dict[str, str]] = {r: {} for r in todo}
    ids = sorted(m["sources"]["files"])
    with progress_bar(len(ids), f"{NAME} voxelise {todo}", progress) as bar:
        for name in ids:
            index = int(Path(name).stem)
            cloud = read_ply(out / m["sources"]["dir"] / name)
            sha = _sha(out / m["sources"]["dir"] / name)
            if sha != m["sources"]["files"][name]:
                from ...io import CorruptFileError

                raise CorruptFileError(out / "ply" / name, "SHA-256 does not match the dataset manifest")
            meta = _scene_meta_from_existing(out, m, name)
            for r in todo:
                files[r][f"{Path(name).stem}.npz"] = _write_grid(out, cloud, r, cfg, index, meta)
            bar.update(1)
    grids = dict(m["grids"])
    for r in todo:
        grids[grid_key(r)] = _grid_entry(r, cfg, files[r])
    write_manifest(
        out, {**{k: v for k, v in m.items() if k not in ("checksum", "format_version")}, "grids": grids}
    )
    return out


def _scene_meta_from_existing(out: Path, m: dict[str, Any], ply_name: str) -> dict[str, Any]:
    """Scene metadata (objects, table colour) of a scene, from any existing grid (they all carry it)."""
    from ..format import read_voxel_sample

    keys = ("scene_id", "n_objects", "objects", "table_color")
    for g in m["grids"].values():
        p = out / g["dir"] / f"{Path(ply_name).stem}.npz"
        if p.exists():
            meta = read_voxel_sample(p, expected_sha256=g["files"].get(p.name)).meta
            return {k: meta[k] for k in keys if k in meta}
    return {"scene_id": Path(ply_name).stem}
