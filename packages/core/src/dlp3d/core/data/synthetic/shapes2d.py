"""``2d-generic-shapes``: flat 2D shapes placed in 3D above a table, rendered to RGB-D with instance masks.

The paper's 2DGenericShapes is "formed by placing flat shapes in 3D and rendering RGB+depth". Here each scene
has 3-7 flat shapes — disc, ellipse, square, rectangle, triangle, hexagon — cut as thin plates (4 mm), each
with a random colour, a nominal size (circumscribed diameter) of 8-18 cm, a random in-plane rotation and a
random height above the table (0-10 cm), parallel to the table top, with non-overlapping footprints; the
table (0.8 x 0.6 m, random muted colour) is the background surface. A steep camera (default: one view,
elevation 75 degrees, 0.6 m from the table centre) sees the shapes as 2D silhouettes, while the depth channel
carries their heights. The shapes then cover about 13 % of a 64 x 64 frame (from 1 m with 5-15 cm shapes,
the first version, 4 %: too little for 3D-DLP-D's particles to find them; see docs/EVALUATION.md).
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...config import Config, doc
from .generic_shapes_rgbd import generate_rgbd_dataset
from .render import CameraConfig, GeomSpec, OffscreenRenderer, RenderedViews, render_scene, yaw_quat
from .shapes import place_footprints, random_object_color, random_table_color

__all__ = ["NAME", "SHAPES_2D", "Shapes2DConfig", "render_2d_scene", "generate_2d_generic_shapes"]

NAME = "2d-generic-shapes"
SHAPES_2D = ("disc", "ellipse", "square", "rectangle", "triangle", "hexagon")


def _default_camera() -> CameraConfig:
    return CameraConfig(elevation=75.0, distance=0.6, fovy=50.0, target=[0.0, 0.0, 0.0])


@dataclass
class Shapes2DConfig(Config):
    """What ``dlp3d-eval data 2d-generic-shapes`` generates."""

    count: int = doc(1000, "number of scenes")
    seed: int = doc(0, "generator seed; scene i uses the random stream (seed, i)")
    n_objects_min: int = doc(3, "fewest shapes per scene")
    n_objects_max: int = doc(7, "most shapes per scene (inclusive)")
    shapes: list[str] = doc(lambda: list(SHAPES_2D), "shape types to draw from", factory=True)
    size_min: float = doc(0.08, "smallest circumscribed diameter (m)")
    size_max: float = doc(0.18, "largest circumscribed diameter (m)")
    aspect_min: float = doc(0.5, "smallest minor/major axis ratio of ellipses and rectangles")
    thickness: float = doc(0.004, "plate thickness (m)")
    height_min: float = doc(0.0, "lowest plate bottom above the table (m)")
    height_max: float = doc(0.10, "highest plate bottom above the table (m)")
    table_size: list[float] = doc(lambda: [0.8, 0.6], "table top extent (x, y), m", factory=True)
    min_gap: float = doc(0.01, "smallest gap between footprints (m)")
    camera: CameraConfig = doc(
        _default_camera, "cameras, image size, depth normalisation planes", factory=True
    )
    min_visible_pixels: int = doc(1, "redraw a scene if a shape covers fewer pixels than this (all views)")
    max_redraws: int = doc(50, "give up (error) after this many redraws of one scene")

    def validate(self) -> None:
        if not 1 <= self.n_objects_min <= self.n_objects_max:
            got = (self.n_objects_min, self.n_objects_max)
            raise ValueError(f"n_objects_min/max: need 1 <= min <= max, got {got}")
        bad = [s for s in self.shapes if s not in SHAPES_2D]
        if bad or not self.shapes:
            raise ValueError(f"shapes: unknown {bad}; choose from {list(SHAPES_2D)}")
        if not 0 < self.size_min <= self.size_max:
            raise ValueError(f"size_min/max: need 0 < min <= max, got {self.size_min}, {self.size_max}")
        if not 0 < self.aspect_min <= 1:
            raise ValueError(f"aspect_min: expected (0, 1], got {self.aspect_min}")
        if not 0 <= self.height_min <= self.height_max or self.thickness <= 0:
            raise ValueError("height_min/height_max/thickness: need 0 <= min <= max and thickness > 0")
        self.camera.validate()

    def generator_block(self) -> dict[str, Any]:
        d = self.to_dict()
        d.pop("count")
        return {"name": NAME, **d}


def _polygon(n: int, radius: float, sx: float = 1.0, sy: float = 1.0) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False) + np.pi / 2
    return np.stack([radius * sx * np.cos(t), radius * sy * np.sin(t)], 1)


def _plate(
    name: str, label: int, shape: str, size: float, aspect: float, cfg: Shapes2DConfig, pos, yaw, rgba
):
    r = size / 2
    h = cfg.thickness / 2
    centre = np.array([pos[0], pos[1], pos[2] + h])
    q = yaw_quat(yaw)
    if shape == "disc":
        return GeomSpec(name, "cylinder", label, rgba, centre, q, size=np.array([r, h]))
    if shape in ("square", "rectangle"):
        a = 1.0 if shape == "square" else aspect
        half = np.array([r / np.sqrt(1 + a * a), r * a / np.sqrt(1 + a * a), h])  # circumscribed radius r
        return GeomSpec(name, "box", label, rgba, centre, q, size=half)
    outline = {
        "ellipse": lambda: _polygon(48, r, 1.0, aspect),
        "triangle": lambda: _polygon(3, r),
        "hexagon": lambda: _polygon(6, r),
    }[shape]()
    verts = np.concatenate(
        [np.c_[outline, np.full(len(outline), -h)], np.c_[outline, np.full(len(outline), h)]], 0
    )
    return GeomSpec(name, "mesh", label, rgba, centre, q, vertices=verts)


def render_2d_scene(
    rng: np.random.Generator, cfg: Shapes2DConfig, renderer: OffscreenRenderer | None = None
) -> tuple[RenderedViews, dict[str, Any]]:
    """Draws and renders one 2D-shapes scene (redrawn until every shape is visible)."""
    cfg.validate()
    for attempt in range(cfg.max_redraws):
        k = int(rng.integers(cfg.n_objects_min, cfg.n_objects_max + 1))
        shapes = [cfg.shapes[i] for i in rng.integers(0, len(cfg.shapes), size=k)]
        sizes = rng.uniform(cfg.size_min, cfg.size_max, size=k)
        aspects = rng.uniform(cfg.aspect_min, 1.0, size=k)
        yaws = rng.uniform(0, 2 * np.pi, size=k)
        heights = rng.uniform(cfg.height_min, cfg.height_max, size=k)
        colors = [random_object_color(rng) for _ in range(k)]
        table_color = random_table_color(rng)
        centres = place_footprints(rng, sizes / 2, tuple(cfg.table_size), cfg.min_gap)
        if centres is None:
            continue
        geoms = [
            _plate(
                f"obj{i + 1}",
                i + 1,
                shapes[i],
                sizes[i],
                aspects[i],
                cfg,
                (centres[i, 0], centres[i, 1], heights[i]),
                yaws[i],
                np.r_[colors[i], 1.0],
            )
            for i in range(k)
        ]
        views = render_scene(
            geoms,
            cfg.camera,
            table_size=(cfg.table_size[0], cfg.table_size[1]),
            table_rgba=np.r_[table_color, 1.0],
            renderer=renderer,
        )
        counts = np.bincount(views.labels[views.labels >= 0].ravel(), minlength=k + 1)
        if np.all(counts[1:] >= cfg.min_visible_pixels):
            objects = [
                {
                    "label": i + 1,
                    "shape": shapes[i],
                    "size": round(float(sizes[i]), 6),
                    "aspect": round(float(aspects[i]), 6) if shapes[i] in ("ellipse", "rectangle") else 1.0,
                    "yaw": round(float(yaws[i]), 6),
                    "position": [
                        round(float(centres[i, 0]), 6),
                        round(float(centres[i, 1]), 6),
                        round(float(heights[i]), 6),
                    ],
                    "color": [round(float(c), 6) for c in colors[i]],
                }
                for i in range(k)
            ]
            meta = {
                "n_objects": k,
                "objects": objects,
                "table_color": [round(float(v), 6) for v in table_color],
                "redraws": attempt,
            }
            return views, meta
    raise RuntimeError(
        f"{NAME}: no scene with every shape visible (>= {cfg.min_visible_pixels} px) in {cfg.max_redraws} "
        "draws; use more cameras, a larger image or fewer shapes"
    )


def generate_2d_generic_shapes(
    dataset_dir: str | os.PathLike,
    cfg: Shapes2DConfig | None = None,
    *,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
) -> Path:
    """Generates a ``2d-generic-shapes`` RGB-D dataset in ``dataset_dir``; returns the directory."""
    cfg = cfg or Shapes2DConfig()
    cfg.validate()
    return generate_rgbd_dataset(
        dataset_dir,
        name=NAME,
        count=cfg.count,
        seed=cfg.seed,
        camera=cfg.camera,
        generator=cfg.generator_block(),
        make_scene=functools.partial(render_2d_scene, cfg=cfg),
        overwrite=overwrite,
        progress=progress,
        workers=workers,
    )
