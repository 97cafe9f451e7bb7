"""Tabletop primitive scenes: sampling object layouts and vectorised, area-uniform surface sampling.

A scene is a table (top at z = 0, centred at the origin, ``table_size`` metres in x and y) with 3-7 primitives
(cube, sphere, cylinder, cone, capsule) standing on it with non-overlapping footprints. Each primitive has a
nominal size ``s`` (4-12 cm), an anisotropic per-axis scale (0.8-1.3), a random yaw and a random colour.

Unscaled primitives, in the object frame (base on z = 0, z up): cube with edge ``s``; sphere of diameter
``s``; cylinder of diameter and height ``s``; cone of base diameter and height ``s``; capsule of radius
``s / 4`` and total height ``s``. The anisotropic scale multiplies the object-frame axes, then the yaw
rotates about z.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np

from ...config import Config, doc

__all__ = [
    "PRIMITIVES",
    "SceneConfig",
    "ObjectSpec",
    "Scene",
    "sample_scene",
    "sample_object_surface",
    "sample_table",
    "scene_point_cloud",
    "random_object_color",
    "random_table_color",
]

PRIMITIVES = ("cube", "sphere", "cylinder", "cone", "capsule")


@dataclass
class SceneConfig(Config):
    """Layout of a GenericShapes scene (defaults: the authors' generator)."""

    n_objects_min: int = doc(3, "fewest objects per scene")
    n_objects_max: int = doc(7, "most objects per scene (inclusive)")
    primitives: list[str] = doc(lambda: list(PRIMITIVES), "primitive types to draw from", factory=True)
    size_min: float = doc(0.04, "smallest nominal object size s (m)")
    size_max: float = doc(0.12, "largest nominal object size s (m)")
    scale_min: float = doc(0.8, "smallest anisotropic per-axis scale")
    scale_max: float = doc(1.3, "largest anisotropic per-axis scale")
    table_size: list[float] = doc(lambda: [0.8, 0.6], "table top extent (x, y) in metres", factory=True)
    min_gap: float = doc(0.005, "smallest gap between object footprints (m)")
    table_step: float = doc(0.0075, "table-top sampling step of the point cloud (m)")
    points_min: int = doc(2000, "fewest surface points per object")
    points_max: int = doc(6000, "most surface points per object (inclusive)")
    noise_std: float = doc(0.002, "Gaussian point noise, standard deviation (m)")

    def validate(self) -> None:
        if not 1 <= self.n_objects_min <= self.n_objects_max:
            got = (self.n_objects_min, self.n_objects_max)
            raise ValueError(f"n_objects_min/max: need 1 <= min <= max, got {got}")
        bad = [p for p in self.primitives if p not in PRIMITIVES]
        if bad or not self.primitives:
            raise ValueError(f"primitives: unknown {bad}; choose from {list(PRIMITIVES)}")
        if not 0 < self.size_min <= self.size_max:
            raise ValueError(f"size_min/max: need 0 < min <= max, got {self.size_min}, {self.size_max}")
        if not 0 < self.scale_min <= self.scale_max:
            raise ValueError(f"scale_min/max: need 0 < min <= max, got {self.scale_min}, {self.scale_max}")
        if len(self.table_size) != 2 or min(self.table_size) <= 0:
            raise ValueError(f"table_size: expected two positive extents, got {self.table_size}")
        if not 1 <= self.points_min <= self.points_max:
            got = (self.points_min, self.points_max)
            raise ValueError(f"points_min/max: need 1 <= min <= max, got {got}")


@dataclass
class ObjectSpec:
    """One placed primitive. ``label`` is its instance label (1..K)."""

    label: int
    shape: str
    size: float  # nominal size s (m)
    scale: np.ndarray  # [3] anisotropic object-frame scale
    yaw: float  # rotation about z (rad)
    position: np.ndarray  # [3] world position of the object-frame origin (base centre; z = 0)
    color: np.ndarray  # [3] RGB in [0, 1]
    footprint_radius: float = 0.0  # radius of a circle that contains the footprint (m)

    @property
    def half_extents(self) -> np.ndarray:
        """Object-frame half extents ``[3]`` (x, y half widths, z half height) after scaling."""
        s = self.size
        return np.array([s / 2, s / 2, s / 2]) * self.scale

    @property
    def height(self) -> float:
        return float(self.size * self.scale[2])

    def rotation(self) -> np.ndarray:
        """``[3, 3]`` yaw rotation object -> world."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_world(self, p_obj: np.ndarray) -> np.ndarray:
        """Object-frame (already scaled) points ``[N, 3]`` -> world."""
        return p_obj @ self.rotation().T + self.position

    def describe(self) -> dict:
        return {
            "label": self.label,
            "shape": self.shape,
            "size": round(float(self.size), 6),
            "scale": [round(float(v), 6) for v in self.scale],
            "yaw": round(float(self.yaw), 6),
            "position": [round(float(v), 6) for v in self.position],
            "color": [round(float(v), 6) for v in self.color],
        }


@dataclass
class Scene:
    objects: list[ObjectSpec]
    table_color: np.ndarray  # [3] RGB in [0, 1]
    table_size: tuple[float, float]
    extra: dict = field(default_factory=dict)


def random_object_color(rng: np.random.Generator) -> np.ndarray:
    """A saturated random colour (HSV: any hue, saturation 0.55-1, value 0.55-1)."""
    h, s, v = rng.uniform(0, 1), rng.uniform(0.55, 1.0), rng.uniform(0.55, 1.0)
    return np.array(colorsys.hsv_to_rgb(h, s, v))


def random_table_color(rng: np.random.Generator) -> np.ndarray:
    """A muted table colour (greys and light woods: hue 0.05-0.12, saturation 0-0.35, value 0.3-0.7)."""
    h, s, v = rng.uniform(0.05, 0.12), rng.uniform(0.0, 0.35), rng.uniform(0.3, 0.7)
    return np.array(colorsys.hsv_to_rgb(h, s, v))


def _footprint_radius(shape: str, size: float, scale: np.ndarray) -> float:
    hx, hy = size / 2 * scale[0], size / 2 * scale[1]
    if shape == "cube":
        return float(np.hypot(hx, hy))
    if shape == "capsule":
        return float(max(hx, hy) / 2)  # capsule radius s/4
    return float(max(hx, hy))


def place_footprints(
    rng: np.random.Generator,
    radii: np.ndarray,
    extent: tuple[float, float],
    min_gap: float,
    max_tries: int = 200,
) -> np.ndarray | None:
    """Non-overlapping centres ``[K, 2]`` for discs of ``radii`` inside the rectangle ``extent`` centred at 0.

    Rejection sampling, one disc at a time, vectorised over ``max_tries`` candidates; None if some disc fits
    nowhere (the caller redraws the scene).
    """
    centres = np.zeros((len(radii), 2))
    half = np.asarray(extent, dtype=np.float64) / 2
    for k, r in enumerate(radii):
        lo, hi = -half + r, half - r
        if np.any(hi < lo):
            return None
        cand = rng.uniform(lo, hi, size=(max_tries, 2))
        if k:
            dist = np.linalg.norm(cand[:, None, :] - centres[None, :k], axis=-1)
            ok = np.all(dist >= radii[None, :k] + r + min_gap, axis=1)
        else:
            ok = np.ones(max_tries, dtype=bool)
        hit = np.flatnonzero(ok)
        if hit.size == 0:
            return None
        centres[k] = cand[hit[0]]
    return centres


def sample_scene(rng: np.random.Generator, cfg: SceneConfig, max_redraws: int = 100) -> Scene:
    """Draws a scene layout (objects, colours, poses) from ``rng``."""
    cfg.validate()
    for _ in range(max_redraws):
        k = int(rng.integers(cfg.n_objects_min, cfg.n_objects_max + 1))
        shapes = [cfg.primitives[i] for i in rng.integers(0, len(cfg.primitives), size=k)]
        sizes = rng.uniform(cfg.size_min, cfg.size_max, size=k)
        scales = rng.uniform(cfg.scale_min, cfg.scale_max, size=(k, 3))
        yaws = rng.uniform(0, 2 * np.pi, size=k)
        radii = np.array([_footprint_radius(sh, s, a) for sh, s, a in zip(shapes, sizes, scales)])
        centres = place_footprints(rng, radii, tuple(cfg.table_size), cfg.min_gap)
        if centres is None:
            continue
        objects = [
            ObjectSpec(
                label=i + 1,
                shape=shapes[i],
                size=float(sizes[i]),
                scale=scales[i],
                yaw=float(yaws[i]),
                position=np.array([centres[i, 0], centres[i, 1], 0.0]),
                color=random_object_color(rng),
                footprint_radius=float(radii[i]),
            )
            for i in range(k)
        ]
        return Scene(objects, random_table_color(rng), (float(cfg.table_size[0]), float(cfg.table_size[1])))
    raise RuntimeError(
        f"sample_scene: could not place the objects on a {cfg.table_size} table in {max_redraws} draws; "
        "use a bigger table, fewer or smaller objects"
    )


# --------------------------------------------------------------------------------- surface sampling
def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _sample_unscaled(shape: str, s: float, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform points and outward normals ``[n, 3]`` on the unscaled primitive (object frame)."""
    if shape == "cube":
        h = s / 2
        p = rng.uniform(-h, h, size=(n, 3))
        axis = rng.integers(0, 3, size=n)
        sign = rng.choice(np.array([-1.0, 1.0]), size=n)
        rows = np.arange(n)
        p[rows, axis] = sign * h
        nrm = np.zeros((n, 3))
        nrm[rows, axis] = sign
        p[:, 2] += h
        return p, nrm
    if shape == "sphere":
        u = _unit_vectors(rng, n)
        return u * (s / 2) + np.array([0.0, 0.0, s / 2]), u
    theta = rng.uniform(0, 2 * np.pi, size=n)
    ct, st = np.cos(theta), np.sin(theta)
    if shape == "cylinder":
        r, h = s / 2, s
        areas = np.array([2 * np.pi * r * h, np.pi * r * r, np.pi * r * r])
        part = rng.choice(3, size=n, p=areas / areas.sum())
        rad = np.where(part == 0, r, r * np.sqrt(rng.uniform(0, 1, size=n)))
        z = np.where(part == 0, rng.uniform(0, h, size=n), np.where(part == 1, h, 0.0))
        p = np.stack([rad * ct, rad * st, z], 1)
        nrm = np.where(
            (part == 0)[:, None],
            np.stack([ct, st, np.zeros(n)], 1),
            np.stack([np.zeros(n), np.zeros(n), np.where(part == 1, 1.0, -1.0)], 1),
        )
        return p, nrm
    if shape == "cone":
        r, h = s / 2, s
        slant = np.hypot(r, h)
        areas = np.array([np.pi * r * slant, np.pi * r * r])
        part = rng.choice(2, size=n, p=areas / areas.sum())
        t = np.sqrt(rng.uniform(0, 1, size=n))  # lateral: distance fraction from the apex (area-uniform)
        rad = r * t
        z = np.where(part == 0, h * (1 - t), 0.0)
        p = np.stack([rad * ct, rad * st, z], 1)
        lat = np.stack([h * ct, h * st, np.full(n, r)], 1) / slant
        nrm = np.where((part == 0)[:, None], lat, np.array([0.0, 0.0, -1.0]))
        return p, nrm
    if shape == "capsule":
        r = s / 4
        length = s - 2 * r
        areas = np.array([2 * np.pi * r * length, 4 * np.pi * r * r])
        part = rng.choice(2, size=n, p=areas / areas.sum())
        u = _unit_vectors(rng, n)
        cap_centre = np.where(u[:, 2] >= 0, r + length, r)
        side = np.stack([r * ct, r * st, r + rng.uniform(0, length, size=n)], 1)
        cap = u * r + np.stack([np.zeros(n), np.zeros(n), cap_centre], 1)
        p = np.where((part == 0)[:, None], side, cap)
        nrm = np.where((part == 0)[:, None], np.stack([ct, st, np.zeros(n)], 1), u)
        return p, nrm
    raise ValueError(f"shape: unknown primitive {shape!r}; choose from {list(PRIMITIVES)}")


def sample_object_surface(obj: ObjectSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` area-uniform world points on the scaled, rotated, placed primitive (no noise).

    Scaling by ``a`` changes the local area element by ``|det a| * ||a^{-1} n||``; points drawn uniformly on
    the unscaled shape are kept with probability proportional to ``||a^{-1} n||`` (vectorised rejection).
    """
    inv = 1.0 / obj.scale
    wmax = float(inv.max())
    chunks: list[np.ndarray] = []
    have = 0
    while have < n:
        m = int(2 * (n - have)) + 16
        p, nrm = _sample_unscaled(obj.shape, obj.size, m, rng)
        w = np.linalg.norm(nrm * inv, axis=1) / wmax
        keep = rng.uniform(0, 1, size=m) < w
        chunks.append(p[keep])
        have += int(keep.sum())
    p = np.concatenate(chunks, 0)[:n] * obj.scale
    return obj.to_world(p)


def sample_table(extent: tuple[float, float], step: float) -> np.ndarray:
    """Regular grid on the table top (z = 0) with spacing ``step``: ``[N, 3]``."""
    hx, hy = extent[0] / 2, extent[1] / 2
    xs = np.arange(-hx, hx + 1e-9, step)
    ys = np.arange(-hy, hy + 1e-9, step)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    return np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)


def scene_point_cloud(scene: Scene, cfg: SceneConfig, rng: np.random.Generator):
    """The scene's coloured, labelled point cloud (table label 0, objects 1..K), with Gaussian noise.

    Returns:
        ``(points [N, 3] float64, colors [N, 3] float32 in [0, 1], labels [N] int64)``.
    """
    pts = [sample_table(scene.table_size, cfg.table_step)]
    cols = [np.broadcast_to(scene.table_color, pts[0].shape)]
    labs = [np.zeros(len(pts[0]), dtype=np.int64)]
    for obj in scene.objects:
        n = int(rng.integers(cfg.points_min, cfg.points_max + 1))
        pts.append(sample_object_surface(obj, n, rng))
        cols.append(np.broadcast_to(obj.color, (n, 3)))
        labs.append(np.full(n, obj.label, dtype=np.int64))
    p = np.concatenate(pts, 0)
    if cfg.noise_std > 0:
        p = p + rng.normal(scale=cfg.noise_std, size=p.shape)
    return p, np.concatenate(cols, 0).astype(np.float32), np.concatenate(labs, 0)
