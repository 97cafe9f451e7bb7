"""Tabletop scenes of real meshes: ``shapenet-scenes`` (ShapeNetCore v2) and ``robosuite-objects`` (the object
meshes robosuite ships), voxelised like ``generic-shapes``.

Scene ``i`` (random stream ``(seed, i)``): 2-5 objects, each a model drawn uniformly (category first, then
model), rotated to z-up, scaled uniformly so that its largest extent is 8-22 cm, given a random yaw and placed
with non-overlapping footprints (5 mm gap; footprint = circle around the model's xy box) on the same
0.8 x 0.6 m table as GenericShapes (top at z = 0, centred at the origin, sampled on a 7.5 mm grid, random
colour); 2000-6000 area-uniform surface points per object coloured from the mesh materials (``Kd``, times the
``map_Kd`` texture where readable; grey without a material); 2 mm Gaussian noise on every point. Workspace box
(fixed): ``(-0.41, -0.31, -0.01)`` .. ``(0.41, 0.31, 0.24)`` m (22 cm objects + noise).

Sources:

* :func:`shapenet_library` — ``<src>/<synset>/<model>/models/model_normalized.obj`` (+ ``.mtl``) for the five
  categories of :data:`SHAPENET_CATEGORIES` (chair, table, mug, bottle, lamp), ``models_per_category`` (70)
  models each drawn with the seed from the sorted model ids. ShapeNetCore v2 models are y-up.
* :func:`robosuite_library` — ``robosuite/models/assets/objects/meshes/*.obj`` with a material file (bottle,
  bread, can, cereal, handles, lemon, milk; z-up), found with ``importlib.util.find_spec`` without importing
  robosuite. Labelled ``source: "robosuite object meshes"`` in the manifest, never ShapeNet.
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from ...config import Config, doc
from ..format import MANIFEST_NAME, sample_id, split_ids
from ..registry import DatasetUnavailableError
from ..synthetic.common import existing_manifest, scene_rng
from ..synthetic.shapes import place_footprints, random_table_color, sample_table
from ._clouds import SceneCloud, add_cloud_resolutions, round_cloud, write_cloud_dataset
from .meshes import Mesh, read_mesh, sample_surface

__all__ = [
    "SHAPENET_CATEGORIES",
    "MeshModel",
    "MeshLibrary",
    "MeshScenesConfig",
    "shapenet_library",
    "robosuite_library",
    "robosuite_mesh_dir",
    "make_scene",
    "generate_mesh_scenes",
    "WORKSPACE_PMIN",
    "WORKSPACE_PMAX",
]

#: ShapeNetCore v2 synset id -> category (the authors' five)
SHAPENET_CATEGORIES = {
    "03001627": "chair",
    "04379243": "table",
    "03797390": "mug",
    "02876657": "bottle",
    "03636649": "lamp",
}
WORKSPACE_PMIN = (-0.41, -0.31, -0.01)
WORKSPACE_PMAX = (0.41, 0.31, 0.24)
SHAPENET_SOURCE = "ShapeNetCore v2"
ROBOSUITE_SOURCE = "robosuite object meshes"
_Y_UP = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # (x, y, z)_yup -> (x, -z, y): y-up to z-up


@dataclass(frozen=True)
class MeshModel:
    category: str
    model_id: str
    path: str
    up: str  # "y" or "z"


@dataclass(frozen=True)
class MeshLibrary:
    """The models a scene draws from, grouped by category, and where they came from."""

    source: str
    root: str
    models: tuple[MeshModel, ...]

    def categories(self) -> list[str]:
        return sorted({m.category for m in self.models})

    def describe(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "root": self.root,
            "models": [f"{m.category}/{m.model_id}" for m in self.models],
        }


@dataclass
class MeshScenesConfig(Config):
    """Scene layout of the mesh scene datasets (defaults: the paper's / issue's)."""

    count: int = doc(1000, "number of scenes (the paper uses about 40 000)")
    seed: int = doc(0, "generator seed; scene i uses the random stream (seed, i)")
    resolutions: list[int] = doc(lambda: [64], "voxel grid resolutions N (N^3) to write", factory=True)
    n_objects_min: int = doc(2, "fewest objects per scene")
    n_objects_max: int = doc(5, "most objects per scene (inclusive)")
    extent_min: float = doc(0.08, "smallest largest-extent of an object (m)")
    extent_max: float = doc(0.22, "largest largest-extent of an object (m)")
    table_size: list[float] = doc(lambda: [0.8, 0.6], "table top extent (x, y), m", factory=True)
    min_gap: float = doc(0.005, "smallest gap between object footprints (m)")
    table_step: float = doc(0.0075, "table-top sampling step (m)")
    points_min: int = doc(2000, "fewest surface points per object")
    points_max: int = doc(6000, "most surface points per object (inclusive)")
    noise_std: float = doc(0.002, "Gaussian point noise, standard deviation (m)")
    pmin: list[float] = doc(lambda: list(WORKSPACE_PMIN), "workspace box minimum (x, y, z), m", factory=True)
    pmax: list[float] = doc(lambda: list(WORKSPACE_PMAX), "workspace box maximum (x, y, z), m", factory=True)

    def validate(self) -> None:
        if self.count < 1:
            raise ValueError(f"count: need at least one scene, got {self.count}")
        if not 1 <= self.n_objects_min <= self.n_objects_max:
            raise ValueError(
                f"n_objects_min/max: need 1 <= min <= max, got {self.n_objects_min}, {self.n_objects_max}"
            )
        if not 0 < self.extent_min <= self.extent_max:
            raise ValueError(f"extent_min/max: need 0 < min <= max, got {self.extent_min}, {self.extent_max}")
        if not 1 <= self.points_min <= self.points_max:
            raise ValueError(
                f"points_min/max: need 1 <= min <= max, got {self.points_min}, {self.points_max}"
            )

    def generator_block(self, library: MeshLibrary) -> dict[str, Any]:
        body = {k: v for k, v in self.to_dict().items() if k not in ("count", "resolutions")}
        return {**body, **library.describe()}


# ----------------------------------------------------------------------------------------------- libraries
def shapenet_library(src: str | os.PathLike, *, models_per_category: int = 70, seed: int = 0) -> MeshLibrary:
    """The ShapeNetScenes models under a ShapeNetCore v2 directory ``src`` (see the module docstring).

    Raises:
        DatasetUnavailableError: ``src`` or one of the five category folders is missing or empty.
    """
    root = Path(src)
    if not root.is_dir():
        raise DatasetUnavailableError(
            f"ShapeNetCore v2 not found at {root}: put it at <root>/external/ShapeNetCore.v2/"
            "<synset>/<model>/models/model_normalized.obj (https://shapenet.org, ShapeNetCore v2)"
        )
    models: list[MeshModel] = []
    for k, (synset, cat) in enumerate(sorted(SHAPENET_CATEGORIES.items())):
        d = root / synset
        ids = (
            sorted(p.parent.parent.name for p in d.glob("*/models/model_normalized.obj"))
            if d.is_dir()
            else []
        )
        if not ids:
            raise DatasetUnavailableError(
                f"{d}: no <model>/models/model_normalized.obj for category {cat!r} (synset {synset}); "
                "ShapeNetScenes needs all five categories (chair, table, mug, bottle, lamp)"
            )
        if len(ids) > models_per_category:
            pick = np.random.default_rng([seed, k]).choice(len(ids), models_per_category, replace=False)
            ids = [ids[i] for i in sorted(pick)]
        models += [MeshModel(cat, i, str(d / i / "models" / "model_normalized.obj"), "y") for i in ids]
    return MeshLibrary(SHAPENET_SOURCE, str(root), tuple(models))


def robosuite_mesh_dir() -> Path:
    """robosuite's object mesh folder, located without importing robosuite (core does not depend on it)."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise DatasetUnavailableError(
            "robosuite-objects needs the meshes robosuite ships: pip install robosuite==1.5.2 (the policy "
            "package's dependency)"
        )
    d = Path(list(spec.submodule_search_locations)[0]) / "models" / "assets" / "objects" / "meshes"
    if not d.is_dir():
        raise DatasetUnavailableError(f"robosuite is installed but has no object meshes at {d}")
    return d


def robosuite_library(mesh_dir: str | os.PathLike | None = None) -> MeshLibrary:
    """robosuite's textured object meshes (OBJ files with a material file next to them), one category each."""
    d = Path(mesh_dir) if mesh_dir is not None else robosuite_mesh_dir()
    objs = sorted(p for p in d.glob("*.obj") if p.with_suffix(".mtl").exists())
    if not objs:
        raise DatasetUnavailableError(f"{d}: no OBJ meshes with material files")
    return MeshLibrary(ROBOSUITE_SOURCE, str(d), tuple(MeshModel(p.stem, p.stem, str(p), "z") for p in objs))


@lru_cache(maxsize=512)
def _load_model(path: str, up: str) -> tuple[Mesh, np.ndarray, np.ndarray]:
    """The mesh rotated to z-up and its (min, max) box."""
    mesh = read_mesh(path)
    if up == "y":
        mesh.vertices = mesh.vertices @ _Y_UP.T
    lo, hi = mesh.bounds()
    if np.max(hi - lo) <= 0:
        raise ValueError(f"{path}: degenerate mesh (zero extent)")
    return mesh, lo, hi


# ----------------------------------------------------------------------------------------------- scenes
def make_scene(library: MeshLibrary, cfg: MeshScenesConfig, index: int, max_redraws: int = 100) -> SceneCloud:
    """Scene ``index`` as its cloud (table label 0, objects 1..K) and metadata."""
    rng = scene_rng(cfg.seed, index)
    cats = library.categories()
    by_cat = {c: [m for m in library.models if m.category == c] for c in cats}
    for _ in range(max_redraws):
        k = int(rng.integers(cfg.n_objects_min, cfg.n_objects_max + 1))
        picks = []
        for _j in range(k):
            c = cats[int(rng.integers(len(cats)))]
            picks.append(by_cat[c][int(rng.integers(len(by_cat[c])))])
        extents = rng.uniform(cfg.extent_min, cfg.extent_max, size=k)
        yaws = rng.uniform(0, 2 * np.pi, size=k)
        loaded = [_load_model(m.path, m.up) for m in picks]
        scales = np.array([e / np.max(hi - lo) for e, (_, lo, hi) in zip(extents, loaded)])
        radii = np.array([0.5 * np.hypot(*(hi - lo)[:2]) * s for s, (_, lo, hi) in zip(scales, loaded)])
        centres = place_footprints(rng, radii, tuple(cfg.table_size), cfg.min_gap)
        if centres is not None:
            break
    else:
        raise RuntimeError(
            f"make_scene: could not place the objects on a {cfg.table_size} table in {max_redraws} draws"
        )
    table = sample_table(tuple(cfg.table_size), cfg.table_step)
    table_color = random_table_color(rng)
    pts, cols, labs, objects = (
        [table],
        [np.broadcast_to(table_color, table.shape)],
        [np.zeros(len(table), int)],
        [],
    )
    for j, (m, (mesh, lo, hi)) in enumerate(zip(picks, loaded)):
        n = int(rng.integers(cfg.points_min, cfg.points_max + 1))
        p, c = sample_surface(mesh, n, rng)
        base = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        cy, sy = np.cos(yaws[j]), np.sin(yaws[j])
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        pos = np.array([centres[j, 0], centres[j, 1], 0.0])
        pts.append(((p - base) * scales[j]) @ R.T + pos)
        cols.append(c)
        labs.append(np.full(n, j + 1, dtype=np.int64))
        objects.append(
            {
                "label": j + 1,
                "category": m.category,
                "model": m.model_id,
                "extent": round(float(extents[j]), 6),
                "scale": round(float(scales[j]), 6),
                "yaw": round(float(yaws[j]), 6),
                "position": [round(float(v), 6) for v in pos],
                "n_points": n,
            }
        )
    p = np.concatenate(pts, 0)
    if cfg.noise_std > 0:
        p = p + rng.normal(scale=cfg.noise_std, size=p.shape)
    cloud = round_cloud(p, np.concatenate(cols, 0), np.concatenate(labs, 0))
    meta = {
        "scene_id": sample_id(index),
        "n_objects": k,
        "objects": objects,
        "mesh_source": library.source,
        "table_color": [round(float(v), 6) for v in table_color],
    }
    return SceneCloud(cloud, meta)


def generate_mesh_scenes(
    dataset_dir: str | os.PathLike,
    library: MeshLibrary,
    cfg: MeshScenesConfig | None = None,
    *,
    name: str,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Builds (or completes with missing resolutions) a mesh-scene dataset in ``dataset_dir``."""
    cfg = cfg or MeshScenesConfig()
    cfg.validate()
    out = Path(dataset_dir)
    gen = {"name": name, **cfg.generator_block(library)}
    m = existing_manifest(out, gen, overwrite)
    if m is not None and m["count"] == cfg.count:
        return add_cloud_resolutions(out, cfg.resolutions, progress=progress)
    if (out / MANIFEST_NAME).exists():
        (out / MANIFEST_NAME).unlink()  # a partial rebuild never leaves a manifest describing other files
    return write_cloud_dataset(
        out,
        name=name,
        generator=gen,
        scenes=(make_scene(library, cfg, i) for i in range(cfg.count)),
        count=cfg.count,
        resolutions=cfg.resolutions,
        workspace=(cfg.pmin, cfg.pmax),
        splits=split_ids(cfg.count),
        labels="-1 empty, 0 table, k >= 1 object k (placement order)",
        extra={"source": library.source, "categories": library.categories()},
        progress=progress,
    )
