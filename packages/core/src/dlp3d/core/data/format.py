"""On-disk format of dlp3d datasets (voxel and RGB-D): sample files, manifest, integrity checks.

See docs/DATA_FORMAT.md for the full description. In short, a dataset is a directory::

    <dataset>/manifest.json            format_version, kind, generator (name, config, seed), counts, splits,
                                       per-file SHA-256, workspace box / cameras, and its own checksum
    <dataset>/ply/000000.ply           (voxel datasets from point clouds) coloured, labelled source cloud
    <dataset>/vox_64x64x64/000000.npz  (voxel datasets) sparse grid: coords int16 [N, 3] (d, h, w),
                                       rgb uint8 [N, 3], labels int16 [N], meta (JSON string)
    <dataset>/samples/000000.npz       (RGB-D datasets) rgb uint8 [V, H, W, 3], depth float32 [V, H, W]
                                       (metric z-depth, 0 = invalid), labels int16 [V, H, W], K [V, 3, 3],
                                       T_wc [V, 4, 4], near, far, meta

Every write is atomic (:mod:`dlp3d.core.io`); every read checks the file's SHA-256 against the manifest (when
given) and its structure, raising :class:`dlp3d.core.io.CorruptFileError` naming the file and the problem.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..geometry import VoxelGrid
from ..geometry.coords import grid_shape
from ..io import CorruptFileError, atomic_write_bytes, atomic_write_json, read_json, sha256_bytes, sha256_file

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "SPLITS",
    "VoxelSample",
    "RGBDSample",
    "grid_key",
    "grid_dir_name",
    "sample_id",
    "split_ids",
    "write_npz",
    "read_npz",
    "write_voxel_sample",
    "read_voxel_sample",
    "dense_from_sparse",
    "write_rgbd_sample",
    "read_rgbd_sample",
    "write_manifest",
    "read_manifest",
    "dataset_checksum",
    "verify_dataset",
]

FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
SPLITS = ("train", "val", "test")
SPLIT_FRACTIONS = (0.8, 0.1, 0.1)
_REGENERATE = "delete the dataset directory and regenerate it (dlp3d-eval data <name> ...)"


def _corrupt(path: str | os.PathLike, problem: str) -> CorruptFileError:
    return CorruptFileError(path, problem, _REGENERATE)


# ----------------------------------------------------------------------------------------------- naming
def sample_id(index: int) -> str:
    """File stem of scene ``index``: zero-padded to 6 digits (``000042``)."""
    return f"{int(index):06d}"


def grid_key(resolution: int | tuple[int, int, int] | list[int]) -> str:
    """Manifest key of a grid resolution: ``"DxHxW"`` (``64`` -> ``"64x64x64"``)."""
    D, H, W = grid_shape(resolution)
    return f"{D}x{H}x{W}"


def grid_dir_name(resolution: int | tuple[int, int, int] | list[int]) -> str:
    """Directory holding the sparse grids of one resolution: ``vox_DxHxW``."""
    return f"vox_{grid_key(resolution)}"


def split_ids(n: int, fractions: tuple[float, float, float] = SPLIT_FRACTIONS) -> dict[str, list[str]]:
    """Deterministic 80/10/10 split of scenes ``0..n-1`` into contiguous blocks (scenes are i.i.d.).

    With ``n >= 3`` the val and test splits each get at least one scene.
    """
    if n < 1:
        raise ValueError(f"split_ids: need at least one sample, got n={n}")
    n_val = int(round(n * fractions[1]))
    n_test = int(round(n * fractions[2]))
    if n >= 3:
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    n_train = n - n_val - n_test
    ids = [sample_id(i) for i in range(n)]
    return {"train": ids[:n_train], "val": ids[n_train : n_train + n_val], "test": ids[n_train + n_val :]}


# ----------------------------------------------------------------------------------------------- npz files
def write_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> str:
    """Writes a compressed npz (``arrays`` + ``meta`` as a JSON string) atomically; returns its SHA-256."""
    buf = io.BytesIO()
    payload = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    payload["meta"] = np.array(json.dumps({"format_version": FORMAT_VERSION, **meta}, sort_keys=True))
    np.savez_compressed(buf, **payload)
    data = buf.getvalue()
    atomic_write_bytes(path, data)
    return sha256_bytes(data)


def read_npz(
    path: str | os.PathLike, *, expected_sha256: str | None = None, required: tuple[str, ...] = ()
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Reads an npz written by :func:`write_npz`: ``(arrays, meta)``.

    Raises:
        FileNotFoundError: the file is missing.
        CorruptFileError: checksum mismatch, truncated/invalid zip, missing keys or unknown format version.
    """
    path = Path(path)
    data = path.read_bytes()
    if expected_sha256 is not None and sha256_bytes(data) != expected_sha256:
        raise _corrupt(path, "SHA-256 does not match the dataset manifest (file changed or truncated)")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, ValueError, OSError, KeyError, zipfile.LargeZipFile) as e:
        raise _corrupt(path, f"not a valid npz sample file ({type(e).__name__}: {e})") from e
    if "meta" not in arrays:
        raise _corrupt(path, "sample file has no 'meta' entry")
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except json.JSONDecodeError as e:
        raise _corrupt(path, f"sample metadata is not valid JSON ({e})") from e
    if meta.get("format_version") != FORMAT_VERSION:
        found = meta.get("format_version")
        raise _corrupt(path, f"format_version {found!r}, this code reads {FORMAT_VERSION}")
    missing = [k for k in required if k not in arrays]
    if missing:
        raise _corrupt(path, f"sample file lacks arrays {missing}")
    return arrays, meta


# ----------------------------------------------------------------------------------------------- voxels
@dataclass
class VoxelSample:
    """A sparse voxel sample as stored.

    Attributes:
        coords: ``[N, 3]`` int64 (d, h, w) indices of the occupied voxels.
        rgb: ``[N, 3]`` uint8 mean colour per occupied voxel, or None (occupancy-only data).
        labels: ``[N]`` int64 instance label per occupied voxel (0 table, k >= 1 object k).
        shape: ``(D, H, W)``. meta: the per-sample metadata (bounds, voxel size, source, ...).
    """

    coords: np.ndarray
    rgb: np.ndarray | None
    labels: np.ndarray
    shape: tuple[int, int, int]
    meta: dict[str, Any]


def write_voxel_sample(
    path: str | os.PathLike, grid: VoxelGrid, *, source: str, meta: dict[str, Any] | None = None
) -> str:
    """Stores a :class:`VoxelGrid` sparsely; returns the file's SHA-256.

    ``grid.labels`` must be set (use labels 0 when the source has none). Colours are stored when the grid has
    RGB channels.
    """
    D, H, W = grid.shape
    if max(D, H, W) > np.iinfo(np.int16).max:
        raise ValueError(f"write_voxel_sample: grid {grid.shape} too large for int16 coordinates")
    if grid.labels is None:
        raise ValueError("write_voxel_sample: the VoxelGrid has no labels; voxelise with per-point labels")
    idx = grid.occupied_indices()
    lab = grid.labels[idx[:, 0], idx[:, 1], idx[:, 2]]
    arrays: dict[str, np.ndarray] = {"coords": idx.astype(np.int16), "labels": lab.astype(np.int16)}
    if grid.mode in ("rgb", "rgbo"):
        rgb = grid.grid[:3, idx[:, 0], idx[:, 1], idx[:, 2]].T
        arrays["rgb"] = np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)
    info = {
        "kind": "voxels",
        "source": source,
        "bounds": {"pmin": grid.pmin.tolist(), "pmax": grid.pmax.tolist()},
        "voxel_size": grid.voxel_size.tolist(),
        "grid_shape": [D, H, W],
        **grid.stats(),
        **(meta or {}),
    }
    return write_npz(path, arrays, info)


def read_voxel_sample(path: str | os.PathLike, *, expected_sha256: str | None = None) -> VoxelSample:
    """Reads and validates a sparse voxel sample (see :func:`write_voxel_sample`)."""
    arrays, meta = read_npz(path, expected_sha256=expected_sha256, required=("coords", "labels"))
    path = Path(path)
    try:
        shape = tuple(int(v) for v in meta["grid_shape"])
        assert len(shape) == 3
    except (KeyError, TypeError, ValueError, AssertionError) as e:
        raise _corrupt(path, "metadata lacks a valid grid_shape [D, H, W]") from e
    coords = arrays["coords"].astype(np.int64)
    n = coords.shape[0] if coords.ndim == 2 else -1
    if coords.ndim != 2 or coords.shape[1] != 3:
        raise _corrupt(path, f"coords must be [N, 3], got {list(coords.shape)}")
    if n and (coords.min() < 0 or np.any(coords.max(0) >= np.array(shape))):
        raise _corrupt(path, f"coords outside the grid {list(shape)}")
    labels = arrays["labels"].astype(np.int64)
    if labels.shape != (n,):
        raise _corrupt(path, f"labels must be [{n}], got {list(labels.shape)}")
    rgb = arrays.get("rgb")
    if rgb is not None and (rgb.shape != (n, 3) or rgb.dtype != np.uint8):
        raise _corrupt(path, f"rgb must be uint8 [{n}, 3], got {rgb.dtype} {list(rgb.shape)}")
    return VoxelSample(coords, rgb, labels, shape, meta)  # type: ignore[arg-type]


def dense_from_sparse(sample: VoxelSample) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """Dense arrays of a sparse sample: ``rgb [3, D, H, W]`` float32 in [0, 1] (None without colour),
    ``occ [1, D, H, W]`` float32 in {0, 1}, ``labels [D, H, W]`` int64 (-1 where empty)."""
    D, H, W = sample.shape
    d, h, w = sample.coords.T
    occ = np.zeros((1, D, H, W), dtype=np.float32)
    occ[0, d, h, w] = 1.0
    labels = np.full((D, H, W), -1, dtype=np.int64)
    labels[d, h, w] = sample.labels
    rgb = None
    if sample.rgb is not None:
        rgb = np.zeros((3, D, H, W), dtype=np.float32)
        rgb[:, d, h, w] = sample.rgb.T.astype(np.float32) / np.float32(255.0)
    return rgb, occ, labels


# ----------------------------------------------------------------------------------------------- RGB-D
@dataclass
class RGBDSample:
    """One stored RGB-D scene with ``V`` views.

    Attributes:
        rgb: ``[V, H, W, 3]`` uint8. depth: ``[V, H, W]`` float32 metric z-depth, 0 where invalid.
        labels: ``[V, H, W]`` int64 (-1 no surface, 0 table/background, k >= 1 object k).
        K: ``[V, 3, 3]`` float64. T_wc: ``[V, 4, 4]`` float64 camera-to-world (OpenCV axes).
        near, far: depth normalisation planes (metres). meta: per-sample metadata.
    """

    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    K: np.ndarray
    T_wc: np.ndarray
    near: float
    far: float
    meta: dict[str, Any]


def write_rgbd_sample(
    path: str | os.PathLike,
    *,
    rgb: np.ndarray,
    depth: np.ndarray,
    labels: np.ndarray,
    K: np.ndarray,
    T_wc: np.ndarray,
    near: float,
    far: float,
    source: str,
    meta: dict[str, Any] | None = None,
) -> str:
    """Stores one multi-view RGB-D sample (shapes as in :class:`RGBDSample`); returns its SHA-256.

    Non-finite or non-positive depth is stored as 0 (invalid).
    """
    rgb = np.asarray(rgb)
    V, H, W = np.shape(depth)
    if rgb.shape != (V, H, W, 3) or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected uint8 [{V}, {H}, {W}, 3], got {rgb.dtype} {list(rgb.shape)}")
    if np.shape(labels) != (V, H, W):
        raise ValueError(f"labels: expected [{V}, {H}, {W}], got {list(np.shape(labels))}")
    if np.shape(K) != (V, 3, 3) or np.shape(T_wc) != (V, 4, 4):
        raise ValueError(f"K/T_wc: expected [{V}, 3, 3] / [{V}, 4, 4], got {np.shape(K)} / {np.shape(T_wc)}")
    if not (0 < near < far):
        raise ValueError(f"near/far: need 0 < near < far, got {near}, {far}")
    d = np.asarray(depth, dtype=np.float32)
    d = np.where(np.isfinite(d) & (d > 0), d, np.float32(0.0)).astype(np.float32)
    arrays = {
        "rgb": rgb,
        "depth": d,
        "labels": np.asarray(labels).astype(np.int16),
        "K": np.asarray(K, dtype=np.float64),
        "T_wc": np.asarray(T_wc, dtype=np.float64),
        "near_far": np.array([near, far], dtype=np.float64),
    }
    info = {"kind": "rgbd", "source": source, "n_views": V, "image_size": [H, W], **(meta or {})}
    return write_npz(path, arrays, info)


def read_rgbd_sample(path: str | os.PathLike, *, expected_sha256: str | None = None) -> RGBDSample:
    """Reads and validates an RGB-D sample (see :func:`write_rgbd_sample`)."""
    arrays, meta = read_npz(
        path, expected_sha256=expected_sha256, required=("rgb", "depth", "labels", "K", "T_wc", "near_far")
    )
    path = Path(path)
    depth = arrays["depth"]
    if depth.ndim != 3 or depth.dtype != np.float32:
        raise _corrupt(path, f"depth must be float32 [V, H, W], got {depth.dtype} {list(depth.shape)}")
    V, H, W = depth.shape
    checks = {
        "rgb": (V, H, W, 3),
        "labels": (V, H, W),
        "K": (V, 3, 3),
        "T_wc": (V, 4, 4),
        "near_far": (2,),
    }
    for k, shp in checks.items():
        if arrays[k].shape != shp:
            raise _corrupt(path, f"{k} must be {list(shp)}, got {list(arrays[k].shape)}")
    near, far = (float(v) for v in arrays["near_far"])
    return RGBDSample(
        arrays["rgb"].astype(np.uint8, copy=False),
        depth,
        arrays["labels"].astype(np.int64),
        arrays["K"],
        arrays["T_wc"],
        near,
        far,
        meta,
    )


# ----------------------------------------------------------------------------------------------- manifest
def dataset_checksum(dataset: Any) -> str | None:
    """The manifest checksum of a loaded dataset (readers keep their ``manifest``), or None for datasets
    without one. Same files, same checksum: it identifies the data a run trained or was evaluated on."""
    manifest = getattr(dataset, "manifest", None)
    return manifest.get("checksum") if isinstance(manifest, dict) else None


def _manifest_checksum(manifest: dict[str, Any]) -> str:
    body = {k: v for k, v in manifest.items() if k != "checksum"}
    return sha256_bytes(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())


def write_manifest(dataset_dir: str | os.PathLike, manifest: dict[str, Any]) -> Path:
    """Writes ``manifest.json`` atomically with ``format_version`` and a checksum of its own content."""
    m = {**manifest, "format_version": FORMAT_VERSION}
    m["checksum"] = _manifest_checksum(m)
    path = Path(dataset_dir) / MANIFEST_NAME
    atomic_write_json(path, m)
    return path


def read_manifest(dataset_dir: str | os.PathLike) -> dict[str, Any]:
    """Reads and validates ``manifest.json`` (format version, self-checksum, splits)."""
    path = Path(dataset_dir) / MANIFEST_NAME
    if not path.exists():
        raise FileNotFoundError(f"dataset manifest not found: {path}")
    m = read_json(path)
    if not isinstance(m, dict):
        raise _corrupt(path, "manifest is not a JSON object")
    if m.get("format_version") != FORMAT_VERSION:
        found = m.get("format_version")
        raise _corrupt(path, f"format_version {found!r}, this code reads {FORMAT_VERSION}")
    if m.get("checksum") != _manifest_checksum(m):
        raise _corrupt(path, "manifest checksum mismatch (edited or truncated)")
    splits = m.get("splits")
    if not isinstance(splits, dict) or any(s not in splits for s in SPLITS):
        raise _corrupt(path, f"manifest lacks the splits {list(SPLITS)}")
    return m


def _file_tables(m: dict[str, Any]) -> list[tuple[str, dict[str, str]]]:
    tables = []
    for key in ("sources", "samples"):
        if key in m:
            tables.append((m[key]["dir"], m[key]["files"]))
    for g in m.get("grids", {}).values():
        tables.append((g["dir"], g["files"]))
    return tables


def verify_dataset(dataset_dir: str | os.PathLike) -> int:
    """Checks every file listed in the manifest against its SHA-256; returns the number of files checked.

    Raises:
        CorruptFileError: on the first missing or mismatching file.
    """
    root = Path(dataset_dir)
    m = read_manifest(root)
    n = 0
    for sub, files in _file_tables(m):
        for name, sha in files.items():
            p = root / sub / name
            if not p.exists():
                raise _corrupt(p, "listed in the manifest but missing")
            if sha256_file(p) != sha:
                raise _corrupt(p, "SHA-256 does not match the dataset manifest")
            n += 1
    return n
