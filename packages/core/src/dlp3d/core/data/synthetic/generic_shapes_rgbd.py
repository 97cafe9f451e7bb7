"""``generic-shapes-rgbd``: GenericShapes scenes rendered to RGB-D with per-pixel instance masks (MuJoCo).

The scene layout is that of ``generic-shapes`` (:mod:`.shapes`: 3-7 primitives with random colours on a
0.8 x 0.6 m table of a random colour). Each primitive becomes one MuJoCo geom with exactly the primitive's
scaled shape: a box (cube), an ellipsoid (sphere) or the convex hull of a fine vertex set (cylinder: 48-gon
prism; cone: 48-gon and apex; capsule: two hemispheres of 8 x 48 vertices). Scenes where some object is
visible in fewer than ``min_visible_pixels`` pixels over all views are redrawn (from the same seeded stream),
so every object appears in the labels.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...config import Config, doc
from ..format import sample_id, split_ids, write_manifest, write_rgbd_sample
from .common import existing_manifest, run_scenes, scene_rng
from .render import CameraConfig, GeomSpec, OffscreenRenderer, RenderedViews, render_scene, yaw_quat
from .shapes import ObjectSpec, SceneConfig, sample_scene

__all__ = [
    "NAME",
    "GenericShapesRGBDConfig",
    "object_geom",
    "render_generic_scene",
    "generate_rgbd_dataset",
    "generate_generic_shapes_rgbd",
]

NAME = "generic-shapes-rgbd"


def _default_camera() -> CameraConfig:
    """One camera 0.62 m from the table centre at 62 degrees elevation.

    From there the objects cover about 13 % of a frame (6 % from the renderer's generic 1.0 m / 50
    degrees), which is what 3D-DLP-D needs to find them at 64 x 64; see docs/EVALUATION.md.
    """
    return CameraConfig(distance=0.62, elevation=62.0)


@dataclass
class GenericShapesRGBDConfig(Config):
    """What ``dlp3d-eval data generic-shapes-rgbd`` generates."""

    count: int = doc(1000, "number of scenes")
    seed: int = doc(0, "generator seed; scene i uses the random stream (seed, i)")
    scene: SceneConfig = doc(
        SceneConfig, "scene layout (the point-sampling fields are unused here)", factory=True
    )
    camera: CameraConfig = doc(
        _default_camera, "cameras, image size, depth normalisation planes", factory=True
    )
    min_visible_pixels: int = doc(1, "redraw a scene if an object covers fewer pixels than this (all views)")
    max_redraws: int = doc(50, "give up (error) after this many redraws of one scene")

    def generator_block(self) -> dict[str, Any]:
        return {
            "name": NAME,
            "seed": self.seed,
            "scene": self.scene.to_dict(),
            "camera": self.camera.to_dict(),
            "min_visible_pixels": self.min_visible_pixels,
        }


def _ring(n: int = 48) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.cos(t), np.sin(t)


def _unscaled_vertices(shape: str, s: float) -> np.ndarray:
    """Vertices of the unscaled primitive (object frame, base on z = 0) whose convex hull is the shape."""
    c, si = _ring()
    if shape == "cylinder":
        r, h = s / 2, s
        ring = np.stack([r * c, r * si, np.zeros_like(c)], 1)
        return np.concatenate([ring, ring + [0, 0, h]], 0)
    if shape == "cone":
        r, h = s / 2, s
        return np.concatenate([np.stack([r * c, r * si, np.zeros_like(c)], 1), [[0.0, 0.0, h]]], 0)
    if shape == "capsule":
        r = s / 4
        length = s - 2 * r
        phi = np.linspace(0, np.pi / 2, 9)  # polar angle from the pole, 8 rings + pole
        rings = []
        for p in phi:
            rr, zz = r * np.sin(p), r * np.cos(p)
            rings.append(np.stack([rr * c, rr * si, np.full_like(c, r + length + zz)], 1))
            rings.append(np.stack([rr * c, rr * si, np.full_like(c, r - zz)], 1))
        return np.unique(np.round(np.concatenate(rings, 0), 9), axis=0)
    raise ValueError(f"no mesh for primitive {shape!r}")


def object_geom(obj: ObjectSpec) -> GeomSpec:
    """The MuJoCo geom of a placed primitive (label = the object's instance label)."""
    rgba = np.concatenate([obj.color, [1.0]])
    q = yaw_quat(obj.yaw)
    name = f"obj{obj.label}"
    if obj.shape in ("cube", "sphere"):
        half = obj.half_extents
        pos = obj.position + np.array([0.0, 0.0, half[2]])
        kind = "box" if obj.shape == "cube" else "ellipsoid"
        return GeomSpec(name, kind, obj.label, rgba, pos, q, size=half)
    verts = _unscaled_vertices(obj.shape, obj.size) * obj.scale
    return GeomSpec(name, "mesh", obj.label, rgba, obj.position.copy(), q, vertices=verts)


def render_generic_scene(
    rng: np.random.Generator, cfg: GenericShapesRGBDConfig, renderer: OffscreenRenderer | None = None
) -> tuple[RenderedViews, dict[str, Any]]:
    """Draws and renders one scene (redrawing until every object is visible); returns views and metadata."""
    for attempt in range(cfg.max_redraws):
        scene = sample_scene(rng, cfg.scene)
        geoms = [object_geom(o) for o in scene.objects]
        views = render_scene(
            geoms,
            cfg.camera,
            table_size=scene.table_size,
            table_rgba=np.concatenate([scene.table_color, [1.0]]),
            renderer=renderer,
        )
        counts = np.bincount(views.labels[views.labels >= 0].ravel(), minlength=len(geoms) + 1)
        if np.all(counts[1:] >= cfg.min_visible_pixels):
            meta = {
                "n_objects": len(scene.objects),
                "objects": [o.describe() for o in scene.objects],
                "table_color": [round(float(v), 6) for v in scene.table_color],
                "redraws": attempt,
            }
            return views, meta
    raise RuntimeError(
        f"{NAME}: no scene with every object visible (>= {cfg.min_visible_pixels} px) in {cfg.max_redraws} "
        "draws; use more cameras, a larger image or fewer objects"
    )


def generate_rgbd_dataset(
    dataset_dir: str | os.PathLike,
    *,
    name: str,
    count: int,
    seed: int,
    camera: CameraConfig,
    generator: dict[str, Any],
    make_scene: Callable[[np.random.Generator, OffscreenRenderer], tuple[RenderedViews, dict[str, Any]]],
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> Path:
    """Renders ``count`` scenes with ``make_scene(rng, renderer=renderer)`` into an RGB-D dataset.

    The format is described in docs/DATA_FORMAT.md; a finished dataset of the same ``generator`` block and
    ``count`` is left as it is. ``make_scene`` must be picklable when ``workers > 1`` (a ``functools.partial``
    of a module-level function); each worker process keeps its own offscreen renderer.
    """
    camera.validate()
    if count < 1:
        raise ValueError(f"count: need at least one scene, got {count}")
    out = Path(dataset_dir)
    m = existing_manifest(out, generator, overwrite)
    if m is not None and m["count"] == count:
        return out
    job = functools.partial(
        _render_scenes, out=out, name=name, seed=seed, camera=camera, make_scene=make_scene
    )
    results = run_scenes(job, count, workers=workers, desc=name, progress=progress)
    files = {f"{sample_id(i)}.npz": sha for i, (sha, _, _) in enumerate(results)}
    n_objects = [k for _, k, _ in results]
    cams = results[0][2]
    splits = split_ids(count)
    write_manifest(
        out,
        {
            "kind": "rgbd",
            "name": name,
            "generator": generator,
            "count": count,
            "counts": {k: len(v) for k, v in splits.items()},
            "splits": splits,
            "n_views": camera.n_views,
            "image_size": [camera.image_size, camera.image_size],
            "near": camera.near,
            "far": camera.far,
            "cameras": cams,
            "labels": "-1 no surface (invalid depth), 0 table, k >= 1 object k",
            "n_objects": n_objects,
            "samples": {"dir": "samples", "files": files},
        },
    )
    return out


def _render_scenes(
    indices: list[int],
    on_done,
    *,
    out: Path,
    name: str,
    seed: int,
    camera: CameraConfig,
    make_scene: Callable[..., tuple[RenderedViews, dict[str, Any]]],
) -> list[tuple[str, int, list[dict[str, Any]]]]:
    """Renders and writes scenes ``indices``: ``(sha256, n_objects, cameras)`` per scene."""
    results = []
    with OffscreenRenderer(camera.image_size) as renderer:
        for i in indices:
            views, meta = make_scene(scene_rng(seed, i), renderer=renderer)
            sid = sample_id(i)
            sha = write_rgbd_sample(
                out / "samples" / f"{sid}.npz",
                rgb=views.rgb,
                depth=views.depth,
                labels=views.labels,
                K=views.K,
                T_wc=views.T_wc,
                near=camera.near,
                far=camera.far,
                source=f"{name} scene {sid} (MuJoCo render)",
                meta={"scene_id": sid, **meta},
            )
            cams = [
                {"name": f"cam{v}", "K": views.K[v].tolist(), "T_wc": views.T_wc[v].tolist()}
                for v in range(len(views.K))
            ]
            results.append((sha, int(meta["n_objects"]), cams))
            if on_done is not None:
                on_done()
    return results


def generate_generic_shapes_rgbd(
    dataset_dir: str | os.PathLike,
    cfg: GenericShapesRGBDConfig | None = None,
    *,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> Path:
    """Generates a ``generic-shapes-rgbd`` dataset in ``dataset_dir``; returns the directory."""
    cfg = cfg or GenericShapesRGBDConfig()
    cfg.scene.validate()
    return generate_rgbd_dataset(
        dataset_dir,
        name=NAME,
        count=cfg.count,
        seed=cfg.seed,
        camera=cfg.camera,
        generator=cfg.generator_block(),
        make_scene=functools.partial(render_generic_scene, cfg=cfg),
        overwrite=overwrite,
        progress=progress,
        workers=workers,
    )
