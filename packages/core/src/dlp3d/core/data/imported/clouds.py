"""Cropping user clouds to the dataset box and writing them as a point-cloud voxel dataset (shared by the PLY
and the RGB-D importers)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ...geometry import PointCloud, crop_to_box
from ..external._clouds import SceneCloud, round_cloud, write_cloud_dataset
from ..format import MANIFEST_NAME, split_ids
from ..synthetic.common import existing_manifest
from .common import IMPORTED_KEY, SceneStats, SourceFileError

__all__ = ["crop_scene", "write_imported_voxels"]


def crop_scene(
    path: Path, cloud: PointCloud, box: tuple[list[float], list[float]], stats: SceneStats, rgb: bool
) -> PointCloud:
    """The scene's points inside the half-open box (NaN/inf points and points outside dropped and counted in
    ``stats``), at the stored precision. ``path`` names the file in errors.

    Raises:
        SourceFileError: no colours although ``rgb``; no finite point inside the box.
    """
    if rgb and cloud.colors is None:
        raise SourceFileError(
            path,
            "has no red/green/blue colours, but an RGB dataset needs them (import with --channels occ "
            "for occupancy only)",
        )
    if not rgb:
        cloud = PointCloud(cloud.points, None, cloud.labels)
    if cloud.labels is None:
        cloud = PointCloud(cloud.points, cloud.colors, np.zeros(len(cloud), dtype=np.int64))
    crop = crop_to_box(cloud, *box)
    stats.n_points, stats.n_nonfinite, stats.n_outside = crop.n_points, crop.n_nonfinite, crop.n_outside
    stats.n_kept = len(crop.cloud)
    if stats.n_kept == 0:
        finite = cloud.points[np.isfinite(cloud.points).all(1)]
        where = (
            f"its {len(finite)} finite points span {np.round(finite.min(0), 4).tolist()} .. "
            f"{np.round(finite.max(0), 4).tolist()}"
            if len(finite)
            else "it has no finite point"
        )
        raise SourceFileError(
            path,
            f"no points inside the box {box[0]} .. {box[1]} ({where}); check --box and the units (metres)",
        )
    c = crop.cloud
    if c.colors is None:
        return PointCloud(np.asarray(c.points, dtype=np.float32), None, c.labels)
    return round_cloud(c.points, c.colors, c.labels)


def write_imported_voxels(
    out: Path,
    *,
    name: str,
    generator: dict[str, Any],
    imported: dict[str, Any],
    scenes: Iterable[tuple[PointCloud, SceneStats]],
    count: int,
    resolutions: list[int],
    box: tuple[list[float], list[float]],
    rgb: bool,
    overwrite: bool,
    progress: bool,
) -> Path:
    """Writes ``out`` (PLY + grids + manifest, docs/DATA_FORMAT.md) from the cropped scenes.

    The same ``generator`` block as an existing dataset there reuses it (and only adds missing
    resolutions); another one needs ``overwrite``.
    """
    from ..external._clouds import add_cloud_resolutions

    if existing_manifest(out, generator, overwrite) is not None:
        return add_cloud_resolutions(out, resolutions, progress=progress)
    if (out / MANIFEST_NAME).exists():
        (out / MANIFEST_NAME).unlink()
    if count < 1:
        raise ValueError(f"{name}: no scenes to import")
    per_scene: list[dict[str, Any]] = []

    def gen():
        for i, (cloud, st) in enumerate(scenes):
            per_scene.append(st.to_dict())
            labs = np.unique(cloud.labels)
            meta = {
                "scene_id": f"{i:06d}",
                "n_objects": int(np.count_nonzero(labs > 0)),
                "sources": st.sources,
            }
            yield SceneCloud(cloud, meta)

    # the manifest is written after every scene, so per_scene is complete by then
    extra_holder: dict[str, Any] = {IMPORTED_KEY: {**imported, "scenes": per_scene}}
    return write_cloud_dataset(
        out,
        name=name,
        generator=generator,
        scenes=gen(),
        count=count,
        resolutions=resolutions,
        workspace=box,
        splits=split_ids(count),
        labels="-1 empty, 0 table/background, k >= 1 object k (the source's labels; 0 where it gave none)",
        extra=extra_holder,
        desc=f"{name} import",
        progress=progress,
        has_rgb=rgb,
    )
