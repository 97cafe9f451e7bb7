"""``rgbd-scenes-v2``: UW RGB-D Scenes v2 clouds with the paper's tabletop rearrangement augmentation.

Input (``<src>/pc/NN.ply`` + ``<src>/pc/NN.label``, the dataset's ``rgbd-scenes-v2_pc`` archive): a coloured
point cloud and a text file whose first number is the point count followed by one integer label per point.

Per scene (paper, appendix "Real-world"):

1. **Segments.** The *table* is the label with at least 10 000 points whose planar extent (its span along its
   first principal axis) lies in [0.5, 2.5] m (the most-supported one if several qualify); *background* labels
   span over 2 m along some axis or hold over 40 % of the points; every other label is an object candidate.
   (The paper measures the table's XY span; the raw UW frame is not z-up, so we measure it in the segment's
   principal frame, which is the XY span once the table is horizontal.)
2. **Components.** Candidates are split into connected components of a 2 cm voxel grid (6-neighbourhood; all
   labels at once with a sparse voxel hash + ``scipy.sparse.csgraph``); components with >= 500 points are
   object instances. Only components standing on the table are kept (centroid inside the table's UV bounds, 5
   cm margin; lowest point within 10 cm of the table top).
3. **Plane and canonical frame.** RANSAC (200 iterations of 3-point samples, 1 cm inlier threshold, vectorised
   and seeded; ranked on 50 000 random table points when there are more) on the table points gives
   ``n^T x = d``; ``n`` is flipped towards the objects (mean signed
   distance of their centroids) and ``d`` shifted so the 98th percentile of the table's signed distances lies
   on the plane (its top). The canonical table frame has ``x = u``, ``y = v`` (the paper's basis), ``z = n``,
   turned in the plane onto the table's principal axes (so the UV box is tight), its origin at the centre
   of the table's 2nd-98th percentile UV box on the plane: the table normal is +z and
   the top is z = 0.
4. **Rearrangement** (``augmentations`` = 5 per scene, each its own random stream ``(seed, scene, a)``): every
   object gets a random uniform scale (0.8-1.2 about its base centre) and a target UV drawn uniformly from the
   table's UV box shrunk by a 5 cm margin and half the object's footprint; its contact point goes onto the
   plane and it is lifted to a 3 mm clearance. A placement whose AABB, grown by 2 cm, overlaps one placed
   before is rejected; up to 100 draws (vectorised). If all fail the object keeps its original pose when that
   is collision-free, and is left out otherwise (recorded as ``dropped``), so every scene is collision-free.
5. **Voxelisation** on the scene's own box (the paper's centring/scaling for consistent coverage): the table's
   UV box plus 2 cm, from 2 cm below the top to ``height`` (0.35 m) above it; mean RGB per voxel, labels 0
   table / k object k (background and small components are not in the grid).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...config import Config, doc
from ...geometry import PointCloud, read_ply
from ...io import CorruptFileError
from ..format import MANIFEST_NAME, SPLITS, sample_id, split_ids
from ..registry import DatasetUnavailableError
from ..synthetic.common import existing_manifest
from ._clouds import SceneCloud, add_cloud_resolutions, round_cloud, write_cloud_dataset

__all__ = [
    "NAME",
    "UWScenesConfig",
    "SceneSegments",
    "find_scenes",
    "read_label_file",
    "read_uw_scene",
    "segment_scene",
    "fit_plane_ransac",
    "make_plane_frame",
    "connected_components",
    "canonical_scene",
    "rearrange",
    "generate_rgbd_scenes_v2",
]

NAME = "rgbd-scenes-v2"
_REDOWNLOAD = (
    "re-extract rgbd-scenes-v2_pc.zip (http://rgbd-dataset.cs.washington.edu/dataset/rgbd-scenes-v2/)"
)


@dataclass
class UWScenesConfig(Config):
    """The paper's rules for segments, plane, components, rearrangement and voxelisation."""

    seed: int = doc(0, "seed of RANSAC and of the rearrangements (stream (seed, scene, augmentation))")
    augmentations: int = doc(5, "rearranged copies per scene")
    resolutions: list[int] = doc(lambda: [64], "voxel grid resolutions N (N^3) to write", factory=True)
    table_min_points: int = doc(10_000, "a table label has at least this many points")
    table_span_min: float = doc(0.5, "smallest planar extent of the table (m)")
    table_span_max: float = doc(2.5, "largest planar extent of the table (m)")
    background_span: float = doc(2.0, "labels spanning more than this along some axis are background (m)")
    background_fraction: float = doc(
        0.4, "labels holding more than this fraction of the points are background"
    )
    component_voxel: float = doc(0.02, "voxel size of the connected-component grid (m)")
    component_min_points: int = doc(500, "smallest object component (points)")
    on_table_height: float = doc(0.10, "an object's lowest point is at most this far from the table top (m)")
    ransac_iters: int = doc(200, "RANSAC iterations")
    ransac_threshold: float = doc(0.01, "RANSAC inlier distance (m)")
    top_percentile: float = doc(98.0, "percentile of table heights that defines the top surface")
    uv_percentiles: list[float] = doc(
        lambda: [2.0, 98.0], "robust table UV bounds (percentiles)", factory=True
    )
    boundary_margin: float = doc(0.05, "placement margin from the table edge (m)")
    clearance: float = doc(0.003, "gap between a placed object and the table top (m)")
    collision_margin: float = doc(0.02, "AABB growth of the collision test (m)")
    placement_tries: int = doc(100, "placement draws per object")
    scale_min: float = doc(0.8, "smallest random object scale")
    scale_max: float = doc(1.2, "largest random object scale")
    box_margin: float = doc(0.02, "voxel box margin around the table's UV bounds (m)")
    box_below: float = doc(0.02, "voxel box extent below the table top (m)")
    height: float = doc(0.35, "voxel box height above the table top (m)")

    def validate(self) -> None:
        if self.augmentations < 1:
            raise ValueError(f"augmentations: need at least 1, got {self.augmentations}")
        if not 0 < self.scale_min <= self.scale_max:
            raise ValueError(f"scale_min/max: need 0 < min <= max, got {self.scale_min}, {self.scale_max}")
        if not self.resolutions or min(self.resolutions) < 1:
            raise ValueError(f"resolutions: need positive grid sizes, got {self.resolutions}")


# ----------------------------------------------------------------------------------------------- reading
def find_scenes(src: str | os.PathLike) -> list[tuple[Path, Path]]:
    """``(ply, label)`` pairs under ``<src>/pc/`` (or ``<src>`` itself), sorted by scene number."""
    src = Path(src)
    pc = src / "pc" if (src / "pc").is_dir() else src
    plys = sorted(pc.glob("*.ply"), key=lambda p: (int(p.stem) if p.stem.isdigit() else 10**9, p.stem))
    pairs = [(p, p.with_suffix(".label")) for p in plys if p.with_suffix(".label").exists()]
    if not pairs:
        raise DatasetUnavailableError(
            f"no UW RGB-D Scenes v2 clouds under {pc}: put pc/NN.ply and pc/NN.label (rgbd-scenes-v2_pc.zip "
            "from http://rgbd-dataset.cs.washington.edu/dataset/rgbd-scenes-v2/) at "
            "<root>/external/rgbd-scenes-v2/pc/"
        )
    return pairs


def read_label_file(path: str | os.PathLike, n_points: int | None = None) -> np.ndarray:
    """Per-point labels of a ``.label`` file: the point count, then one integer per point.

    Raises:
        CorruptFileError: not integers, a count that disagrees with the values (truncated file) or with
            ``n_points`` (the cloud).
    """
    path = Path(path)
    text = path.read_text(errors="replace")
    if re.search(r"[^\s\d+-]", text):
        bad = re.search(r"[^\s\d+-]+", text).group(0)[:20]
        raise CorruptFileError(path, f"label file holds a non-integer token {bad!r}", _REDOWNLOAD)
    vals = np.array(text.split(), dtype=np.int64)
    if vals.size == 0:
        raise CorruptFileError(path, "label file is empty", _REDOWNLOAD)
    count, labels = int(vals[0]), vals[1:]
    if count != labels.size:
        raise CorruptFileError(
            path,
            f"label file announces {count} points but holds {labels.size} labels (truncated?)",
            _REDOWNLOAD,
        )
    if n_points is not None and labels.size != n_points:
        raise CorruptFileError(path, f"{labels.size} labels for a cloud of {n_points} points", _REDOWNLOAD)
    return labels


def read_uw_scene(ply: str | os.PathLike, label: str | os.PathLike) -> PointCloud:
    """A UW scene cloud with its raw per-point labels (colours required)."""
    full = read_ply(ply, label_property="__none__")
    if full.colors is None:
        raise CorruptFileError(ply, "PLY vertices have no red/green/blue colours", _REDOWNLOAD)
    labels = read_label_file(label, len(full))
    keep = np.isfinite(full.points).all(1)  # NaN points carry no surface
    return PointCloud(full.points[keep], full.colors[keep], labels[keep])


# ----------------------------------------------------------------------------------------------- geometry
def fit_plane_ransac(
    points: np.ndarray,
    rng: np.random.Generator,
    n_iter: int = 200,
    threshold: float = 0.01,
    chunk: int = 25,
    score_points: int = 50_000,
) -> tuple[np.ndarray, float, int]:
    """RANSAC plane ``n^T x = d`` of ``points [N, 3]``: ``(n [3] unit, d, inliers)``.

    All candidate planes are drawn at once and scored in ``[n, chunk]`` distance blocks; with more than
    ``score_points`` points the candidates are ranked on a random subset of that size (the inlier fraction
    is then known to about 0.2 %) and the winner's inliers are counted on all points."""
    N = points.shape[0]
    if N < 3:
        raise ValueError(f"fit_plane_ransac: need at least 3 points, got {N}")
    if N < 64:
        idx = np.stack([rng.choice(N, 3, replace=False) for _ in range(n_iter)])
    else:
        idx = rng.integers(0, N, size=(n_iter, 3))
    p1, p2, p3 = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    nrm = np.cross(p2 - p1, p3 - p1)
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-9
    nrm = nrm[ok] / ln[ok, None]
    d = np.einsum("ij,ij->i", nrm, p1[ok])
    if nrm.shape[0] == 0:
        raise ValueError("fit_plane_ransac: all samples degenerate (collinear points)")
    sub = points if N <= score_points else points[rng.choice(N, score_points, replace=False)]
    counts = np.concatenate(
        [
            (np.abs(sub @ nrm[s : s + chunk].T - d[s : s + chunk]) < threshold).sum(0)
            for s in range(0, nrm.shape[0], chunk)
        ]
    )
    b = int(np.argmax(counts))  # first best, like a sequential loop with '>'
    inliers = int(np.count_nonzero(np.abs(points @ nrm[b] - d[b]) < threshold))
    return nrm[b], float(d[b]), inliers


def make_plane_frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal in-plane basis ``(u, v)`` with ``u x v = n`` (the paper's construction)."""
    n = normal / np.linalg.norm(normal)
    up = np.array([0.0, 0.0, 1.0])
    if abs(up @ n) > 0.95:
        up = np.array([1.0, 0.0, 0.0])
    u = np.cross(up, n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return u, v / np.linalg.norm(v)


def connected_components(points: np.ndarray, groups: np.ndarray, voxel: float) -> np.ndarray:
    """Component id per point: 6-connected occupied voxels of size ``voxel``, never joining different
    ``groups`` (labels). Vectorised: voxel hash, neighbour binary search, sparse-graph components."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    ijk = np.floor(points / voxel).astype(np.int64)
    ijk -= ijk.min(0)
    g = np.unique(groups, return_inverse=True)[1].astype(np.int64)
    dims = ijk.max(0) + 3  # +1 guard on each side keeps neighbours of the last voxel distinct
    key = ((g * dims[0] + ijk[:, 0] + 1) * dims[1] + ijk[:, 1] + 1) * dims[2] + ijk[:, 2] + 1
    ukeys, inv = np.unique(key, return_inverse=True)
    rows, cols = [], []
    for step in (1, dims[2], dims[2] * dims[1]):  # +z, +y, +x neighbours (same group: same key prefix)
        nb = ukeys + step
        pos = np.searchsorted(ukeys, nb)
        hit = (pos < ukeys.size) & (ukeys[np.minimum(pos, ukeys.size - 1)] == nb)
        rows.append(np.flatnonzero(hit))
        cols.append(pos[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(ukeys.size, ukeys.size))
    _, comp = cc(graph, directed=False)
    return comp[inv].astype(np.int64)


def _planar_extent(p: np.ndarray) -> np.ndarray:
    """Spans along the principal axes (descending) of ``p [N, 3]``."""
    c = p - p.mean(0)
    _, _, vt = np.linalg.svd(c[:: max(1, len(c) // 20000)], full_matrices=False)
    proj = c @ vt.T
    return proj.max(0) - proj.min(0)


@dataclass
class SceneSegments:
    """A scene in its canonical table frame: ``table [Nt, 3]`` + colours, object instances (points, colours),
    the table's UV box ``uv_lo/uv_hi [2]``, and what was found (labels, plane inliers)."""

    table: np.ndarray
    table_colors: np.ndarray
    objects: list[tuple[np.ndarray, np.ndarray]]
    uv_lo: np.ndarray
    uv_hi: np.ndarray
    info: dict[str, Any]


def segment_scene(cloud: PointCloud, cfg: UWScenesConfig, rng: np.random.Generator) -> SceneSegments:
    """Steps 1-3 of the module docstring: table/background/objects, components, plane, canonical frame."""
    p, col, lab = cloud.points, cloud.colors, cloud.labels
    ulab, counts = np.unique(lab, return_counts=True)
    extents, spans = {}, {}
    for lv in ulab:  # one reduction per label (a dozen labels per scene)
        q = p[lab == lv]
        extents[int(lv)] = q.max(0) - q.min(0)
        spans[int(lv)] = _planar_extent(q) if len(q) >= 3 else np.zeros(3)
    tables = [
        int(lv)
        for lv, c in zip(ulab, counts)
        if c >= cfg.table_min_points and cfg.table_span_min <= spans[int(lv)][0] <= cfg.table_span_max
    ]
    if not tables:
        raise ValueError(
            f"no table segment: no label has >= {cfg.table_min_points} points and a planar extent "
            f"in [{cfg.table_span_min}, {cfg.table_span_max}] m"
        )
    table = max(tables, key=lambda lv: int(counts[ulab == lv][0]))
    n_all = len(p)
    background = [
        int(lv)
        for lv, c in zip(ulab, counts)
        if int(lv) != table
        and (np.max(extents[int(lv)]) > cfg.background_span or c > cfg.background_fraction * n_all)
    ]
    cand = ~np.isin(lab, [table, *background])
    tp, tc = p[lab == table], col[lab == table]
    comp = connected_components(p[cand], lab[cand], cfg.component_voxel)
    ucomp, ccount = np.unique(comp, return_counts=True)
    big = ucomp[ccount >= cfg.component_min_points]
    cp, cc_ = p[cand], col[cand]
    pieces = [(cp[comp == k], cc_[comp == k]) for k in big]
    # plane of the table, oriented towards the objects, top surface at the 98th percentile
    n, d, inl = fit_plane_ransac(tp, rng, cfg.ransac_iters, cfg.ransac_threshold)
    if pieces:
        cents = np.stack([q.mean(0) for q, _ in pieces])
        if float(np.mean(cents @ n - d)) < 0:
            n, d = -n, -d
    d = d + float(np.percentile(tp @ n - d, cfg.top_percentile))
    u, v = make_plane_frame(n)
    # turn the in-plane basis onto the table's principal axes, so the UV box is tight around the table
    tuv = np.stack([tp @ u, tp @ v], 1)
    evec = np.linalg.eigh(np.cov((tuv - tuv.mean(0))[:: max(1, len(tuv) // 20000)].T))[1][:, -1]
    u = evec[0] * u + evec[1] * v
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    lo_p, hi_p = cfg.uv_percentiles
    tuv = np.stack([tp @ u, tp @ v], 1)
    uv_lo, uv_hi = np.percentile(tuv, lo_p, axis=0), np.percentile(tuv, hi_p, axis=0)
    centre = (uv_lo + uv_hi) / 2
    origin = u * centre[0] + v * centre[1] + n * d
    R = np.stack([u, v, n])  # rows: canonical axes in the raw frame

    def to_can(q: np.ndarray) -> np.ndarray:
        return (q - origin) @ R.T

    half = (uv_hi - uv_lo) / 2
    objects = []
    for q, c in pieces:
        qc = to_can(q)
        cen = qc.mean(0)
        if (
            np.all(np.abs(cen[:2]) <= half + cfg.boundary_margin)
            and abs(qc[:, 2].min()) <= cfg.on_table_height
        ):
            objects.append((qc, c))
    info = {
        "table_label": table,
        "background_labels": background,
        "labels": [int(x) for x in ulab],
        "n_components": int(len(big)),
        "n_objects": len(objects),
        "plane_inliers": inl,
        "plane": {"normal": [round(float(x), 6) for x in n], "d": round(float(d), 6)},
    }
    return SceneSegments(to_can(tp), tc, objects, -half, half, info)


def canonical_scene(cloud: PointCloud, cfg: UWScenesConfig, rng: np.random.Generator) -> SceneSegments:
    """Alias of :func:`segment_scene` (the scene in its canonical table frame)."""
    return segment_scene(cloud, cfg, rng)


def _overlap(amin: np.ndarray, amax: np.ndarray, bmin: np.ndarray, bmax: np.ndarray) -> np.ndarray:
    """AABB overlap of candidates ``[T, 3]`` against placed boxes ``[K, 3]``: ``[T]`` any-overlap."""
    if bmin.shape[0] == 0:
        return np.zeros(amin.shape[0], dtype=bool)
    ov = (amax[:, None] >= bmin[None]) & (bmax[None] >= amin[:, None])
    return ov.all(-1).any(-1)


def rearrange(seg: SceneSegments, cfg: UWScenesConfig, rng: np.random.Generator):
    """Step 4: one rearrangement. Returns ``(objects [(points, colours)], placements [dict])`` in the
    canonical frame (only the placed objects, in order)."""
    placed_min, placed_max, out, info = np.zeros((0, 3)), np.zeros((0, 3)), [], []
    m = cfg.collision_margin
    for j, (q, c) in enumerate(seg.objects):
        s = float(rng.uniform(cfg.scale_min, cfg.scale_max))
        lo, hi = q.min(0), q.max(0)
        base = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        qs = (q - base) * s  # base centre at the origin, contact height 0
        half = (hi[:2] - lo[:2]) * s / 2
        a = seg.uv_lo + cfg.boundary_margin + half
        b = seg.uv_hi - cfg.boundary_margin - half
        T = cfg.placement_tries
        target = rng.uniform(0, 1, size=(T, 2)) * np.maximum(b - a, 0) + np.where(b >= a, a, (a + b) / 2)
        z0 = cfg.clearance
        cmin = np.concatenate([target - half, np.full((T, 1), z0)], 1)
        cmax = np.concatenate([target + half, np.full((T, 1), z0 + (hi[2] - lo[2]) * s)], 1)
        bad = _overlap(cmin - m, cmax + m, placed_min, placed_max)
        if not bad.all():
            t = int(np.argmin(bad))
            moved = qs + np.array([target[t, 0], target[t, 1], z0])
            how = "placed"
        else:  # keep the original pose if it is free, else leave the object out
            if _overlap(lo[None] - m, hi[None] + m, placed_min, placed_max)[0]:
                info.append({"object": j, "result": "dropped"})
                continue
            moved, s, how = q, 1.0, "original"
        mn, mx = moved.min(0), moved.max(0)
        placed_min, placed_max = np.vstack([placed_min, mn]), np.vstack([placed_max, mx])
        out.append((moved, c))
        info.append(
            {
                "object": j,
                "result": how,
                "scale": round(s, 6),
                "position": [round(float(x), 6) for x in (mn + mx) / 2],
            }
        )
    return out, info


def scene_box(seg: SceneSegments, cfg: UWScenesConfig) -> tuple[list[float], list[float]]:
    """Step 5's voxel box of a scene (canonical frame)."""
    lo = [float(seg.uv_lo[0] - cfg.box_margin), float(seg.uv_lo[1] - cfg.box_margin), -cfg.box_below]
    hi = [float(seg.uv_hi[0] + cfg.box_margin), float(seg.uv_hi[1] + cfg.box_margin), cfg.height]
    return lo, hi


# ----------------------------------------------------------------------------------------------- dataset
def _scenes(pairs, segs, cfg: UWScenesConfig):
    for s, ((ply, _), seg) in enumerate(zip(pairs, segs)):
        for a in range(cfg.augmentations):
            rng = np.random.default_rng([cfg.seed, s, a + 1])
            objs, placements = rearrange(seg, cfg, rng)
            pts = [seg.table] + [q for q, _ in objs]
            cols = [seg.table_colors] + [c for _, c in objs]
            labs = [np.zeros(len(seg.table), np.int64)] + [
                np.full(len(q), k + 1, np.int64) for k, (q, _) in enumerate(objs)
            ]
            cloud = round_cloud(np.concatenate(pts), np.concatenate(cols), np.concatenate(labs))
            meta = {
                "scene_id": sample_id(s * cfg.augmentations + a),
                "uw_scene": ply.stem,
                "augmentation": a,
                "n_objects": len(objs),
                "objects": placements,
                "segments": seg.info,
            }
            yield SceneCloud(cloud, meta, scene_box(seg, cfg))


def generate_rgbd_scenes_v2(
    dataset_dir: str | os.PathLike,
    src: str | os.PathLike,
    cfg: UWScenesConfig | None = None,
    *,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Converts UW RGB-D Scenes v2 at ``src`` into ``dataset_dir`` (``augmentations`` scenes per UW scene).

    Splits are by UW scene (80/10/10 of the scenes; a scene's augmentations never straddle splits).
    """
    cfg = cfg or UWScenesConfig()
    cfg.validate()
    pairs = find_scenes(src)
    out = Path(dataset_dir)
    gen = {
        "name": NAME,
        **{k: v for k, v in cfg.to_dict().items() if k != "resolutions"},
        "src": str(Path(src).resolve()),
        "scenes": [p.stem for p, _ in pairs],
    }
    m = existing_manifest(out, gen, overwrite)
    if m is not None:
        return add_cloud_resolutions(out, cfg.resolutions, progress=progress)
    if (out / MANIFEST_NAME).exists():
        (out / MANIFEST_NAME).unlink()
    segs = []
    from tqdm.auto import tqdm

    for s, (ply, lab) in enumerate(tqdm(pairs, desc=f"{NAME} segment", disable=not progress)):
        cloud = read_uw_scene(ply, lab)
        try:
            segs.append(segment_scene(cloud, cfg, np.random.default_rng([cfg.seed, s, 0])))
        except ValueError as e:
            raise ValueError(f"{ply}: {e}") from e
    A = cfg.augmentations
    scene_split = split_ids(len(pairs))
    splits = {k: [sample_id(int(i) * A + a) for i in scene_split[k] for a in range(A)] for k in SPLITS}
    boxes = [scene_box(g, cfg) for g in segs]
    ws = (np.min([b[0] for b in boxes], 0).tolist(), np.max([b[1] for b in boxes], 0).tolist())
    return write_cloud_dataset(
        out,
        name=NAME,
        generator=gen,
        scenes=_scenes(pairs, segs, cfg),
        count=len(pairs) * A,
        resolutions=cfg.resolutions,
        workspace=ws,
        splits=splits,
        labels="-1 empty, 0 table, k >= 1 object k (rearranged object instances); per-scene boxes in "
        "scene_bounds (canonical table frame: table normal +z, top at z = 0)",
        extra={"source": "UW RGB-D Scenes v2", "augmentations": A},
        desc=f"{NAME} rearrange + voxelise",
        progress=progress,
    )
