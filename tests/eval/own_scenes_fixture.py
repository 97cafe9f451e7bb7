"""Writers of "your own scenes" for the import tests: random coloured boxes and spheres on a floor as PLY
clouds (a generator unrelated to GenericShapes), and RGB-D frames of a box on a floor seen by a pinhole."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dlp3d.core.geometry import PointCloud, write_ply

BOX = [-0.5, -0.5, -0.05, 0.5, 0.5, 0.45]  # metres: a 1 x 1 m floor and 45 cm above it


def blocks_scene(rng: np.random.Generator, n_objects: int) -> PointCloud:
    """A grey floor (label 0) and ``n_objects`` boxes or spheres (labels 1..n), each a random colour."""
    g = np.linspace(-0.48, 0.48, 40)
    fx, fy = np.meshgrid(g, g)
    pts = [np.stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)], 1)]
    cols = [np.full((fx.size, 3), 0.45)]
    labs = [np.zeros(fx.size, np.int64)]
    for k in range(1, n_objects + 1):
        c = rng.uniform(-0.3, 0.3, 2)
        s = rng.uniform(0.06, 0.12)
        u = rng.normal(size=(600, 3))
        if k % 2:  # sphere surface
            p = u / np.linalg.norm(u, axis=1, keepdims=True) * s
        else:  # box surface: project onto the cube's faces
            p = u / np.abs(u).max(1, keepdims=True) * s
        p += [c[0], c[1], s + 0.005]
        pts.append(p)
        cols.append(np.tile(rng.uniform(0.1, 1.0, 3), (len(p), 1)))
        labs.append(np.full(len(p), k, np.int64))
    return PointCloud(np.concatenate(pts), np.concatenate(cols), np.concatenate(labs))


def write_blocks_folder(src: Path, n: int = 6, seed: int = 0, nan_in_first: int = 7) -> Path:
    """``n`` scenes: the first half with a ``label`` property, the rest with ``<stem>.label`` sidecars; the
    first scene also has ``nan_in_first`` NaN points and 5 points outside :data:`BOX`."""
    src.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(n):
        cloud = blocks_scene(rng, 2 + i % 3)
        pts = cloud.points
        if i == 0:
            pts = np.concatenate([pts, np.full((nan_in_first, 3), np.nan), np.full((5, 3), 3.0)])
            cloud = PointCloud(
                pts,
                np.concatenate([cloud.colors, np.zeros((nan_in_first + 5, 3))]),
                np.concatenate([cloud.labels, np.zeros(nan_in_first + 5, np.int64)]),
            )
        path = src / f"scan_{i:02d}.ply"
        if i < n // 2:
            _write_with_nan(path, cloud)
        else:
            _write_with_nan(path, PointCloud(cloud.points, cloud.colors))
            (src / f"scan_{i:02d}.label").write_text(
                f"{len(cloud)}\n" + "\n".join(str(int(v)) for v in cloud.labels) + "\n"
            )
    return src


def _write_with_nan(path: Path, cloud: PointCloud) -> None:
    """The project's PLY writer refuses NaN points; a scanner's file may hold them, so they are patched in
    after writing the finite ones in their place."""
    bad = ~np.isfinite(cloud.points).all(1)
    pts = cloud.points.copy()
    pts[bad] = 1234.5
    write_ply(path, PointCloud(pts, cloud.colors, cloud.labels))
    if bad.any():
        import io

        from plyfile import PlyData

        ply = PlyData.read(io.BytesIO(path.read_bytes()))
        v = ply["vertex"].data
        for k in "xyz":
            v[k][bad] = np.nan
        buf = io.BytesIO()
        ply.write(buf)
        path.write_bytes(buf.getvalue())


def write_frames_folder(src: Path, n: int = 4, size: tuple[int, int] = (40, 48), seed: int = 0) -> Path:
    """``n`` RGB-D frames (one scene each) of a floor 1 m in front of an identity-pose camera and one box
    nearer to it: 16-bit depth PNGs in millimetres, 8-bit RGB PNGs and label PNGs, one JSON per frame."""
    from PIL import Image

    src.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    H, W = size
    K = [[40.0, 0.0, (W - 1) / 2], [0.0, 40.0, (H - 1) / 2], [0.0, 0.0, 1.0]]
    for i in range(n):
        depth = np.full((H, W), 1000, np.uint16)
        rgb = np.full((H, W, 3), 90, np.uint8)
        lab = np.zeros((H, W), np.uint8)
        r0, c0 = rng.integers(4, H - 16), rng.integers(4, W - 16)
        depth[r0 : r0 + 12, c0 : c0 + 12] = 800
        rgb[r0 : r0 + 12, c0 : c0 + 12] = rng.integers(60, 255, 3)
        lab[r0 : r0 + 12, c0 : c0 + 12] = 1
        depth[0, :3] = 0  # a few invalid pixels
        Image.fromarray(rgb).save(src / f"f{i:03d}.png")
        Image.fromarray(depth).save(src / f"f{i:03d}_depth.png")
        Image.fromarray(lab).save(src / f"f{i:03d}_labels.png")
        frame = {
            "rgb": f"f{i:03d}.png",
            "depth": f"f{i:03d}_depth.png",
            "depth_scale": 0.001,
            "labels": f"f{i:03d}_labels.png",
            "K": K,
            "T_wc": np.eye(4).tolist(),
        }
        (src / f"f{i:03d}.json").write_text(json.dumps(frame))
    return src
