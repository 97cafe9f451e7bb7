"""``dlp3d-eval data ply``: a folder of coloured PLY point clouds -> a voxel dataset (docs/DATA_FORMAT.md).

Input: ``<src>/*.ply`` (one scene per file, sorted by name), each with a ``vertex`` element holding ``x, y,
z`` (metres), ``red, green, blue`` (uchar, or float in [0, 1]) and optionally an integer per-point label
property (``--label-property``, default ``label``: 0 table/background, k >= 1 object k). Labels may instead
come from a sidecar next to the cloud: ``<stem>.label`` (text: one integer per point, optionally preceded
by the point count, as in UW RGB-D Scenes) or ``<stem>.labels.npy`` (an integer array). Without labels every
point gets 0 (the metrics that need instances, e.g. FG-ARI, are then meaningless).

Every cloud is cropped to the fixed box ``--box`` (half-open, like :func:`dlp3d.core.geometry.voxelize`):
NaN/inf points and points outside are dropped and counted per scene in the manifest; the kept points are
stored as ``ply/<id>.ply`` and voxelised at every ``--resolution``. Splits: 80/10/10 contiguous blocks in
file-name order.
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...config import Config, doc
from ...geometry import PointCloud, read_ply
from ...io import CorruptFileError, sha256_file
from .clouds import crop_scene, write_imported_voxels
from .common import SceneStats, SourceFileError, check_box, check_labels, check_name

__all__ = ["PlyImportConfig", "find_ply_files", "read_labelled_ply", "import_ply_folder"]


@dataclass
class PlyImportConfig(Config):
    """How a folder of PLY clouds becomes a voxel dataset."""

    box: list[float] = doc(
        lambda: [], "XMIN YMIN ZMIN XMAX YMAX ZMAX of the voxel box (metres)", factory=True
    )
    resolutions: list[int] = doc(lambda: [64], "voxel grid sizes N (N^3) to write", factory=True)
    channels: str = doc("rgb", "'rgb' (colours required; x = mean RGB) or 'occ' (occupancy only)")
    label_property: str = doc("label", "name of the per-point label property in the PLY files")

    def validate(self) -> None:
        check_box(self.box)
        if not self.resolutions or min(self.resolutions) < 1:
            raise ValueError(f"--resolution: need positive grid sizes, got {self.resolutions}")
        if self.channels not in ("rgb", "occ"):
            raise ValueError(f"--channels: expected 'rgb' or 'occ', got {self.channels!r}")


def find_ply_files(src: str | os.PathLike) -> list[Path]:
    """The ``*.ply`` files directly in ``src``, sorted by name."""
    src = Path(src)
    if not src.is_dir():
        raise FileNotFoundError(f"--src {src}: not a directory")
    files = sorted(p for p in src.iterdir() if p.suffix.lower() == ".ply" and p.is_file())
    if not files:
        raise FileNotFoundError(f"--src {src}: no .ply files in this directory")
    return files


def _sidecar(ply: Path) -> Path | None:
    for p in (ply.with_suffix(".label"), ply.with_name(ply.stem + ".labels.npy")):
        if p.exists():
            return p
    return None


def _read_sidecar(path: Path, n: int) -> np.ndarray:
    if path.suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise SourceFileError(path, f"not a readable .npy label array ({e})") from e
        return check_labels(path, arr, n, "points")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise SourceFileError(path, f"not a readable text label file ({e})") from e
    bad = re.search(r"[^\s\d+-]+", text)
    if bad:
        raise SourceFileError(path, f"label file holds a non-integer token {bad.group(0)[:20]!r}")
    vals = np.array(text.split(), dtype=np.int64)
    if vals.size == n + 1 and vals[0] == n:  # UW style: the count first
        vals = vals[1:]
    return check_labels(path, vals, n, "points")


def read_labelled_ply(path: Path, label_property: str = "label") -> tuple[PointCloud, str]:
    """The cloud of one PLY file with its labels (property, else sidecar, else none) and where they came from.

    Raises:
        SourceFileError: unreadable or malformed file, or labels that do not match the points.
    """
    try:
        cloud = read_ply(path, label_property=label_property)
    except CorruptFileError as e:
        raise SourceFileError(path, f"not a readable PLY point cloud: {e.problem}") from e
    except (OSError, ValueError) as e:
        raise SourceFileError(path, f"not a readable PLY point cloud ({e})") from e
    if cloud.labels is not None:
        check_labels(path, cloud.labels, len(cloud), "points")
        return cloud, f"property {label_property}"
    side = _sidecar(path)
    if side is None:
        return cloud, "none"
    return PointCloud(cloud.points, cloud.colors, _read_sidecar(side, len(cloud))), f"sidecar {side.name}"


def import_ply_folder(
    root: str | os.PathLike,
    name: str,
    src: str | os.PathLike,
    cfg: PlyImportConfig,
    *,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Imports ``src/*.ply`` as the voxel dataset ``<root>/<name>/``; returns its directory.

    Re-running with the same files and settings reuses the dataset (adding missing resolutions); changed
    files or settings need ``overwrite``. A failed first import leaves no dataset directory behind.
    """
    check_name(name)
    cfg.validate()
    box = check_box(cfg.box)
    files = find_ply_files(src)
    rgb = cfg.channels == "rgb"
    sources = {p.name: sha256_file(p) for p in files}
    for p in files:
        side = _sidecar(p)
        if side is not None:
            sources[side.name] = sha256_file(side)
    generator = {
        "name": "ply",
        "src": str(Path(src).resolve()),
        "box": [float(v) for v in cfg.box],
        "channels": cfg.channels,
        "label_property": cfg.label_property,
        "files": sources,
    }
    imported = {"from": "ply", "channels": cfg.channels, "kind": "voxels"}
    out = Path(root) / name
    fresh = not out.exists()

    def scenes():
        for p in files:
            cloud, where = read_labelled_ply(p, cfg.label_property)
            side = _sidecar(p) if where.startswith("sidecar") else None
            st = SceneStats(sources=[p.name] + ([side.name] if side else []), labels=where)
            yield crop_scene(p, cloud, box, st, rgb), st

    try:
        return write_imported_voxels(
            out,
            name=name,
            generator=generator,
            imported=imported,
            scenes=scenes(),
            count=len(files),
            resolutions=cfg.resolutions,
            box=box,
            rgb=rgb,
            overwrite=overwrite,
            progress=progress,
        )
    except BaseException:
        if fresh and out.exists():
            shutil.rmtree(out)
        raise
