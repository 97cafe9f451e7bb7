"""``dlp3d-eval data rgbd``: RGB-D frames with intrinsics and camera poses -> an RGB-D (or voxel) dataset.

Input: ``<src>/*.json``, one per frame (sorted by name), each naming its images relative to itself::

    {
      "rgb": "000000.png",               8-bit RGB (PNG or JPEG; an alpha channel is dropped)
      "depth": "000000_depth.png",       16-bit PNG (value x depth_scale = metres) or .npy float (metres);
                                         z-depth along the optical axis; 0, NaN and inf are invalid
      "depth_scale": 0.001,              metres per depth unit (default 0.001 for PNG, 1.0 for .npy)
      "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],      OpenCV intrinsics in pixels (pixel centres at integers)
      "T_wc": [[r, r, r, tx], [r, r, r, ty], [r, r, r, tz], [0, 0, 0, 1]],
                                         camera-to-world, OpenCV camera axes (x right, y down, z forward)
      "labels": "000000_labels.png",     optional per-pixel instance labels (8/16-bit PNG or .npy int):
                                         0 table/background, k >= 1 object k
      "scene": "kitchen-01"              optional: frames sharing a scene are the views of one sample
    }

Without ``box``: an RGB-D dataset (``samples/<id>.npz``, one sample per scene with its views; every scene
needs the same number of views and every image the same size). With ``box`` and resolutions: each scene's
views are back-projected, fused and cropped to the box like a PLY cloud (:mod:`.ply_folder`) and stored as
a voxel dataset. Invalid depth (0, NaN, inf) is dropped and counted per scene; labels are -1 where the depth
is invalid. Splits: 80/10/10 contiguous blocks in scene order (first appearance in file-name order).
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...config import Config, doc
from ...geometry import PointCloud, backproject, check_camera, concatenate
from ...io import sha256_file
from ..format import MANIFEST_NAME, sample_id, split_ids, write_manifest, write_rgbd_sample
from ..synthetic.common import existing_manifest, progress_bar
from .clouds import crop_scene, write_imported_voxels
from .common import IMPORTED_KEY, SceneStats, SourceFileError, check_box, check_labels, check_name

__all__ = ["RGBDImportConfig", "Frame", "read_frame", "find_frames", "import_rgbd_frames"]


@dataclass
class RGBDImportConfig(Config):
    """How a folder of RGB-D frames becomes a dataset."""

    box: list[float] = doc(
        lambda: [],
        "XMIN YMIN ZMIN XMAX YMAX ZMAX: fuse and voxelise on this box (empty: an RGB-D dataset)",
        factory=True,
    )
    resolutions: list[int] = doc(lambda: [64], "voxel grid sizes N (N^3) with a box", factory=True)
    near: float | None = doc(None, "depth normalisation near plane (m); None: the data's nearest depth")
    far: float | None = doc(None, "depth normalisation far plane (m); None: the data's farthest depth")

    def validate(self) -> None:
        if self.box:
            check_box(self.box)
            if not self.resolutions or min(self.resolutions) < 1:
                raise ValueError(f"--resolution: need positive grid sizes, got {self.resolutions}")
        if self.near is not None and self.far is not None and not 0 < self.near < self.far:
            raise ValueError(f"--near/--far: need 0 < near < far, got {self.near}, {self.far}")


@dataclass
class Frame:
    """One frame as read: ``rgb [H, W, 3]`` uint8, ``depth [H, W]`` float32 metres (NaN where invalid),
    ``labels [H, W]`` int64 or None, ``K``, ``T_wc``, its scene key and the files it came from."""

    path: Path
    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray | None
    K: np.ndarray
    T_wc: np.ndarray
    scene: str
    files: list[Path]


def _image(owner: Path, rel: Any, what: str) -> tuple[np.ndarray, Path]:
    if not isinstance(rel, str) or not rel:
        raise SourceFileError(owner, f"'{what}' must name an image file (a path relative to the JSON)")
    p = (owner.parent / rel).resolve()
    if not p.is_file():
        raise SourceFileError(owner, f"'{what}' names {p}, which does not exist")
    if p.suffix.lower() == ".npy":
        try:
            return np.load(p, allow_pickle=False), p
        except (ValueError, OSError, EOFError) as e:
            raise SourceFileError(p, f"not a readable .npy array ({e})") from e
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(p) as im:
            im.load()
            if what == "rgb":
                if im.mode not in ("RGB", "RGBA"):
                    raise SourceFileError(
                        p, f"has no colours (image mode {im.mode!r}); an RGB image is needed"
                    )
                return np.asarray(im.convert("RGB")), p
            return np.asarray(im), p
    except SourceFileError:
        raise
    except (UnidentifiedImageError, OSError, ValueError) as e:
        raise SourceFileError(p, f"not a readable image ({type(e).__name__}: {e})") from e


def read_frame(path: str | os.PathLike) -> Frame:
    """Reads and checks one frame JSON and its images (see the module docstring).

    Raises:
        SourceFileError: naming the JSON or the image that is missing, unreadable or inconsistent.
    """
    path = Path(path)
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SourceFileError(path, f"not a readable frame JSON ({e})") from e
    if not isinstance(spec, dict):
        raise SourceFileError(path, "a frame JSON must be an object with rgb, depth, K and T_wc")
    missing = [k for k in ("rgb", "depth", "K", "T_wc") if k not in spec]
    if missing:
        raise SourceFileError(path, f"lacks the keys {missing} (see docs/DATA_FORMAT.md, 'Your own scenes')")
    rgb, rgb_p = _image(path, spec["rgb"], "rgb")
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise SourceFileError(
            rgb_p, f"expected an 8-bit RGB image [H, W, 3], got {rgb.dtype} {list(rgb.shape)}"
        )
    raw, depth_p = _image(path, spec["depth"], "depth")
    if raw.ndim != 2:
        raise SourceFileError(depth_p, f"expected a single-channel depth image [H, W], got {list(raw.shape)}")
    if raw.shape != rgb.shape[:2]:
        raise SourceFileError(
            depth_p, f"depth is {list(raw.shape)} pixels but the RGB image is {list(rgb.shape[:2])}"
        )
    scale = spec.get("depth_scale", 1.0 if depth_p.suffix.lower() == ".npy" else 0.001)
    if not isinstance(scale, (int, float)) or not scale > 0:
        raise SourceFileError(path, f"depth_scale must be a positive number, got {scale!r}")
    depth = raw.astype(np.float64) * float(scale)
    with np.errstate(invalid="ignore"):
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    try:
        K, T = check_camera(
            np.asarray(spec["K"], dtype=np.float64), np.asarray(spec["T_wc"], dtype=np.float64)
        )
    except (ValueError, TypeError) as e:
        raise SourceFileError(path, f"bad camera: {e}") from e
    files = [path, rgb_p, depth_p]
    labels = None
    if spec.get("labels") is not None:
        lab, lab_p = _image(path, spec["labels"], "labels")
        if lab.ndim != 2 or lab.shape != raw.shape:
            raise SourceFileError(
                lab_p,
                f"labels are {list(lab.shape)} but the frame is {list(raw.shape)}: one label per pixel",
            )
        labels = check_labels(lab_p, lab, lab.size, "pixels").reshape(lab.shape)
        files.append(lab_p)
    scene = str(spec.get("scene", path.stem))
    return Frame(path, rgb, depth, labels, K, T, scene, files)


def find_frames(src: str | os.PathLike) -> list[Path]:
    """The frame JSON files directly in ``src``, sorted by name."""
    src = Path(src)
    if not src.is_dir():
        raise FileNotFoundError(f"--src {src}: not a directory")
    files = sorted(p for p in src.iterdir() if p.suffix.lower() == ".json" and p.is_file())
    if not files:
        raise FileNotFoundError(f"--src {src}: no frame .json files in this directory (docs/DATA_FORMAT.md)")
    return files


def _scenes(files: list[Path]) -> list[list[Frame]]:
    """Frames grouped into scenes, in order of each scene's first frame."""
    groups: dict[str, list[Frame]] = {}
    for p in files:
        f = read_frame(p)
        groups.setdefault(f.scene, []).append(f)
    return list(groups.values())


def _fused(frames: list[Frame], box, stats: SceneStats) -> PointCloud:
    clouds, invalid = [], 0
    for f in frames:
        lab = f.labels if f.labels is not None else np.zeros(f.depth.shape, np.int64)
        r = backproject(f.depth, f.K, f.T_wc, f.rgb, lab)
        clouds.append(r.cloud)
        invalid += r.n_invalid
    cloud = concatenate(clouds)
    stats.extra["n_invalid_pixels"] = invalid
    return crop_scene(frames[0].path, cloud, box, stats, rgb=True)


def _generator(files: list[Path], src, cfg: RGBDImportConfig) -> dict[str, Any]:
    shas: dict[str, str] = {}
    for p in files:
        shas[p.name] = sha256_file(p)
    return {"name": "rgbd", "src": str(Path(src).resolve()), **cfg.to_dict(), "files": shas}


def import_rgbd_frames(
    root: str | os.PathLike,
    name: str,
    src: str | os.PathLike,
    cfg: RGBDImportConfig,
    *,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Imports the frames in ``src`` as ``<root>/<name>/`` (RGB-D, or voxels with ``cfg.box``)."""
    check_name(name)
    cfg.validate()
    files = find_frames(src)
    scenes = _scenes(files)
    generator = _generator(files, src, cfg)
    # the images' checksums too: a changed image is another dataset
    generator["images"] = {str(q.name): sha256_file(q) for sc in scenes for f in sc for q in f.files[1:]}
    out = Path(root) / name
    fresh = not out.exists()
    try:
        if cfg.box:
            box = check_box(cfg.box)

            def clouds():
                for sc in scenes:
                    st = SceneStats(
                        sources=[f.path.name for f in sc],
                        labels="labels images" if all(f.labels is not None for f in sc) else "none",
                    )
                    yield _fused(sc, box, st), st

            return write_imported_voxels(
                out,
                name=name,
                generator=generator,
                imported={"from": "rgbd", "channels": "rgb", "kind": "voxels"},
                scenes=clouds(),
                count=len(scenes),
                resolutions=cfg.resolutions,
                box=box,
                rgb=True,
                overwrite=overwrite,
                progress=progress,
            )
        return _write_rgbd(out, name, generator, scenes, cfg, overwrite, progress)
    except BaseException:
        if fresh and out.exists():
            shutil.rmtree(out)
        raise


def _write_rgbd(out: Path, name: str, generator, scenes: list[list[Frame]], cfg, overwrite, progress) -> Path:
    if existing_manifest(out, generator, overwrite) is not None:
        return out
    if (out / MANIFEST_NAME).exists():
        (out / MANIFEST_NAME).unlink()
    V = len(scenes[0])
    H, W = scenes[0][0].depth.shape
    for sc in scenes:
        if len(sc) != V:
            raise SourceFileError(
                sc[0].path,
                f"scene {sc[0].scene!r} has {len(sc)} views but the first scene has {V}: every scene "
                "of an RGB-D dataset needs the same number of views",
            )
        for f in sc:
            if f.depth.shape != (H, W):
                raise SourceFileError(
                    f.path,
                    f"is {list(f.depth.shape)} pixels but the first frame is {[H, W]}: all frames of an "
                    "RGB-D dataset need the same size (they are resized to the model's size when loaded)",
                )
    finite = np.concatenate([f.depth[np.isfinite(f.depth)] for sc in scenes for f in sc])
    if finite.size == 0:
        raise SourceFileError(scenes[0][0].path, "no frame has a valid depth pixel")
    near = cfg.near if cfg.near is not None else max(math.floor(float(finite.min()) * 100) / 100, 0.01)
    far = cfg.far if cfg.far is not None else math.ceil(float(finite.max()) * 100) / 100 + 0.01
    if not 0 < near < far:
        raise ValueError(f"--near/--far: need 0 < near < far, got {near}, {far}")
    files: dict[str, str] = {}
    per_scene: list[dict[str, Any]] = []
    n_objects: list[int] = []
    with progress_bar(len(scenes), f"{name} import", progress) as bar:
        for i, sc in enumerate(scenes):
            depth = np.stack([f.depth for f in sc])
            valid = np.isfinite(depth)
            labels = np.stack([f.labels if f.labels is not None else np.zeros((H, W), np.int64) for f in sc])
            labels = np.where(valid, labels, -1)
            sid = sample_id(i)
            n_objects.append(int(len(np.unique(labels[labels > 0]))))
            files[f"{sid}.npz"] = write_rgbd_sample(
                out / "samples" / f"{sid}.npz",
                rgb=np.stack([f.rgb for f in sc]),
                depth=np.where(valid, depth, 0).astype(np.float32),
                labels=labels,
                K=np.stack([f.K for f in sc]),
                T_wc=np.stack([f.T_wc for f in sc]),
                near=near,
                far=far,
                source=",".join(f.path.name for f in sc),
                meta={"scene_id": sid, "scene": sc[0].scene, "n_objects": n_objects[-1]},
            )
            n_inv = int(np.count_nonzero(~valid))
            per_scene.append(
                {
                    "sources": [f.path.name for f in sc],
                    "scene": sc[0].scene,
                    "n_pixels": int(valid.size),
                    "n_invalid_pixels": n_inv,
                    "labels": "labels images" if all(f.labels is not None for f in sc) else "none",
                }
            )
            bar.update(1)
    splits = split_ids(len(scenes))
    write_manifest(
        out,
        {
            "kind": "rgbd",
            "name": name,
            "generator": generator,
            "count": len(scenes),
            "counts": {k: len(v) for k, v in splits.items()},
            "splits": splits,
            "n_views": V,
            "image_size": [H, W],
            "near": near,
            "far": far,
            "cameras": [],
            "labels": "-1 no surface (invalid depth), 0 table/background, k >= 1 object k (0 where the "
            "frames gave no labels)",
            "n_objects": n_objects,
            "samples": {"dir": "samples", "files": files},
            IMPORTED_KEY: {"from": "rgbd", "channels": "rgbd", "kind": "rgbd", "scenes": per_scene},
        },
    )
    return out
