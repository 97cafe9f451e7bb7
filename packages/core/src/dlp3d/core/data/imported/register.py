"""Finds the imported datasets under the data root and registers each one by its name.

An imported dataset is a directory ``<root>/<name>/`` whose ``manifest.json`` has an ``imported`` block
(written by :mod:`.ply_folder` / :mod:`.rgbd_frames`) and ``name`` equal to the directory name. The
registration is persistent in the sense that matters: it is rebuilt from the manifests whenever a name is
looked up that no built-in dataset has, so a dataset imported once is usable by name in every later command.

Its spec loads from ``<root>/<name>/`` of the data root the caller passes, and falls back to the directory it
was found in (so a run with another data root, e.g. ``recon --preset smoke`` and its ``<out>/data``, still
finds it). Voxel options: ``resolution`` (a missing one is added from the stored clouds unless
``generate_missing=False``), ``verify``. RGB-D options: ``views``, ``image_size`` (resize to N × N on load:
RGB antialiased bilinear, depth/labels nearest, intrinsics scaled), ``verify``.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..families import DEFAULT_FAMILY
from ..format import MANIFEST_NAME
from ..readers import MissingResolutionError, RGBDDataset, VoxelDataset
from ..registry import DatasetSpec
from .common import IMPORTED_KEY

__all__ = ["find_imported", "imported_spec"]


def find_imported(root: Path) -> dict[str, dict]:
    """``{name: {"dir", "kind", "channels", "from"}}`` of the imported datasets directly under ``root``."""
    out: dict[str, dict] = {}
    root = Path(root)
    if not root.is_dir():
        return out
    for d in sorted(root.iterdir()):
        m_path = d / MANIFEST_NAME
        if not m_path.is_file():
            continue
        try:
            m = json.loads(m_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue  # not ours to judge here; loading it by name reports the problem
        info = m.get(IMPORTED_KEY) if isinstance(m, dict) else None
        if not isinstance(info, dict) or m.get("name") != d.name:
            continue
        out[d.name] = {
            "dir": d.resolve(),
            "kind": m.get("kind", info.get("kind")),
            "channels": info.get("channels", "rgb"),
            "from": info.get("from", "?"),
        }
    return out


def _dir(root, name: str, home: Path) -> Path:
    d = Path(root) / name
    return d if (d / MANIFEST_NAME).exists() else home


def imported_spec(name: str, info: dict) -> DatasetSpec:
    """The :class:`DatasetSpec` of one imported dataset found by :func:`find_imported`."""
    home = Path(info["dir"])
    how = (
        f"imported from your own files (`dlp3d-eval data {info['from']} --src DIR --name {name} ...`); "
        f"it was found at {home}"
    )
    if info["kind"] == "rgbd":
        from .resize import ResizedRGBD

        def load_rgbd(root, split, *, views="all", image_size=None, resolution=None, verify=True):
            ds = RGBDDataset(_dir(root, name, home), split, views=views, verify=verify)
            size = image_size if image_size is not None else resolution
            return ds if size is None else ResizedRGBD(ds, int(size))

        return DatasetSpec(
            name=name,
            kind="rgbd",
            channels=4,
            load=load_rgbd,
            is_available=lambda root: (_dir(root, name, home) / MANIFEST_NAME).exists(),
            instructions=how,
            summary=f"your RGB-D frames (imported, {home})",
            tags=("imported", "rgbd"),
            family=DEFAULT_FAMILY,  # the generic defaults: no paper family is assumed for your data
            resizable=True,
        )
    channels = "occ" if info["channels"] == "occ" else "rgb"

    def load_voxels(root, split, *, resolution: int = 64, generate_missing: bool = True, verify: bool = True):
        d = _dir(root, name, home)
        try:
            return VoxelDataset(d, split, resolution=resolution, channels=channels, verify=verify)
        except MissingResolutionError:
            if not generate_missing:
                raise
            from ..external._clouds import add_cloud_resolutions

            add_cloud_resolutions(d, [int(resolution)])
            return VoxelDataset(d, split, resolution=resolution, channels=channels, verify=verify)

    return DatasetSpec(
        name=name,
        kind="voxels",
        channels=3 if channels == "rgb" else 1,
        load=load_voxels,
        is_available=lambda root: (_dir(root, name, home) / MANIFEST_NAME).exists(),
        instructions=how,
        summary=f"your {'RGB' if channels == 'rgb' else 'occupancy'} voxels from {info['from']} ({home})",
        tags=("imported", "voxels", channels),
        family=DEFAULT_FAMILY,  # the generic defaults: no paper family is assumed for your data
    )
