"""Synthetic generators (GenericShapes point clouds/voxels and RGB-D, 2D shapes), registry and CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from dlp3d.core.data.format import read_manifest, read_rgbd_sample, read_voxel_sample, verify_dataset
from dlp3d.core.data.registry import get_dataset_spec, list_datasets, load_dataset
from dlp3d.core.data.synthetic.common import DatasetExistsError, scene_rng
from dlp3d.core.data.synthetic.generic_shapes import (
    WORKSPACE_PMAX,
    WORKSPACE_PMIN,
    GenericShapesConfig,
    add_resolutions,
    generate_generic_shapes,
)
from dlp3d.core.data.synthetic.generic_shapes_rgbd import (
    GenericShapesRGBDConfig,
    generate_generic_shapes_rgbd,
    render_generic_scene,
)
from dlp3d.core.data.synthetic.shapes import (
    PRIMITIVES,
    ObjectSpec,
    SceneConfig,
    sample_object_surface,
    sample_scene,
    scene_point_cloud,
)
from dlp3d.core.data.synthetic.shapes2d import Shapes2DConfig, generate_2d_generic_shapes
from dlp3d.core.geometry import backproject, read_ply


def _files(manifest):
    out = dict(manifest.get("samples", {}).get("files", {}))
    out.update({f"ply/{k}": v for k, v in manifest.get("sources", {}).get("files", {}).items()})
    for key, g in manifest.get("grids", {}).items():
        out.update({f"{key}/{k}": v for k, v in g["files"].items()})
    return out


# ------------------------------------------------------------------------------------------ scenes
def test_scene_sampler_follows_the_authors_ranges():
    cfg = SceneConfig()
    rng = np.random.default_rng(1)
    counts = set()
    for _ in range(30):
        scene = sample_scene(rng, cfg)
        k = len(scene.objects)
        counts.add(k)
        assert 3 <= k <= 7
        for o in scene.objects:
            assert o.shape in PRIMITIVES and 0.04 <= o.size <= 0.12
            assert np.all((o.scale >= 0.8) & (o.scale <= 1.3))
            assert abs(o.position[0]) + o.footprint_radius <= 0.4 + 1e-9
            assert abs(o.position[1]) + o.footprint_radius <= 0.3 + 1e-9
        c = np.array([o.position[:2] for o in scene.objects])
        r = np.array([o.footprint_radius for o in scene.objects])
        dist = np.linalg.norm(c[:, None] - c[None], axis=-1)
        np.fill_diagonal(dist, np.inf)
        assert np.all(dist >= r[:, None] + r[None] + cfg.min_gap - 1e-9)  # non-overlapping footprints
        assert len({tuple(np.round(o.color, 6)) for o in scene.objects}) == k  # a colour per object
    assert len(counts) >= 3


def test_surface_sampling_is_on_the_surface_and_area_uniform(rng):
    # cube with anisotropic scale: the fraction of points on the top face equals its share of the area
    o = ObjectSpec(1, "cube", 0.1, np.array([1.3, 0.8, 1.0]), 0.0, np.zeros(3), np.ones(3))
    p = sample_object_surface(o, 60_000, rng)
    a = np.array([0.13, 0.08, 0.1])
    share = a[0] * a[1] / (2 * (a[0] * a[1] + a[0] * a[2] + a[1] * a[2]))
    assert np.mean(np.abs(p[:, 2] - 0.1) < 1e-12) == pytest.approx(share, abs=0.01)
    # ellipsoid: points satisfy the implicit equation, stand on the table
    o = ObjectSpec(1, "sphere", 0.1, np.array([1.2, 0.9, 1.1]), 0.7, np.array([0.1, -0.05, 0.0]), np.ones(3))
    p = sample_object_surface(o, 5000, rng)
    R = o.rotation()
    q = (p - o.position) @ R  # world -> object frame
    q[:, 2] -= 0.05 * 1.1
    np.testing.assert_allclose(((q / (0.05 * o.scale)) ** 2).sum(1), 1.0, atol=1e-9)
    for shape in PRIMITIVES:
        o = ObjectSpec(1, shape, 0.08, np.array([1.1, 0.9, 1.2]), 0.3, np.zeros(3), np.ones(3))
        p = sample_object_surface(o, 3000, rng)
        assert len(p) == 3000 and p[:, 2].min() >= -1e-12 and p[:, 2].max() <= 0.08 * 1.2 + 1e-12
        if shape != "cone":  # (a cone's top is a single point)
            assert p[:, 2].max() == pytest.approx(0.08 * 1.2, abs=2e-3)


def test_scene_point_cloud_counts_labels_and_noise():
    cfg = SceneConfig()
    rng = scene_rng(0, 5)
    scene = sample_scene(rng, cfg)
    p, c, lab = scene_point_cloud(scene, cfg, rng)
    n_table = int((lab == 0).sum())
    assert n_table == len(np.arange(-0.4, 0.4 + 1e-9, 0.0075)) * len(np.arange(-0.3, 0.3 + 1e-9, 0.0075))
    for o in scene.objects:
        n = int((lab == o.label).sum())
        assert 2000 <= n <= 6000
        np.testing.assert_allclose(c[lab == o.label], np.broadcast_to(o.color, (n, 3)), atol=1e-6)
    assert np.std(p[lab == 0, 2]) == pytest.approx(0.002, rel=0.1)  # 2 mm noise on the flat table


# ------------------------------------------------------------------------------------------ generic-shapes
@pytest.fixture(scope="module")
def voxel_ds(tmp_path_factory):
    d = tmp_path_factory.mktemp("gs") / "generic-shapes"
    generate_generic_shapes(d, GenericShapesConfig(count=4, seed=7, resolutions=[16, 32]), progress=False)
    return d


@pytest.mark.slow
def test_generic_shapes_is_deterministic_and_complete(voxel_ds, tmp_path):
    m = read_manifest(voxel_ds)
    assert m["counts"] == {"train": 2, "val": 1, "test": 1}
    assert m["workspace"] == {"pmin": list(WORKSPACE_PMIN), "pmax": list(WORKSPACE_PMAX)}
    assert verify_dataset(voxel_ds) == 12
    # same seed -> byte-identical files; the 16^3 grids added later from the PLYs equal those made directly
    d2 = tmp_path / "again"
    generate_generic_shapes(d2, GenericShapesConfig(count=4, seed=7, resolutions=[32]), progress=False)
    add_resolutions(d2, [16], progress=False)
    assert _files(read_manifest(d2)) == _files(m)
    d3 = tmp_path / "other"
    generate_generic_shapes(d3, GenericShapesConfig(count=4, seed=8, resolutions=[16]), progress=False)
    assert _files(read_manifest(d3))["ply/000000.ply"] != _files(m)["ply/000000.ply"]
    with pytest.raises(DatasetExistsError, match="overwrite"):
        generate_generic_shapes(d3, GenericShapesConfig(count=4, seed=9, resolutions=[16]), progress=False)


def test_generic_shapes_every_object_in_labels_and_colours(voxel_ds):
    m = read_manifest(voxel_ds)
    for i, name in enumerate(sorted(m["sources"]["files"])):
        cloud = read_ply(voxel_ds / "ply" / name)
        k = m["n_objects"][i]
        assert set(np.unique(cloud.labels).tolist()) == set(range(k + 1))
        for key in ("16x16x16", "32x32x32"):
            s = read_voxel_sample(voxel_ds / m["grids"][key]["dir"] / name.replace(".ply", ".npz"))
            assert set(np.unique(s.labels).tolist()) == set(range(k + 1)), (name, key)
            assert s.meta["n_objects"] == k and s.meta["source"] == f"ply/{name}"
            # each object's voxels carry (mostly) that object's colour
            for obj in s.meta["objects"]:
                mine = s.labels == obj["label"]
                mean = s.rgb[mine].astype(float).mean(0) / 255
                assert np.abs(mean - np.array(obj["color"])).max() < 0.2
            assert s.meta["n_points"] == len(cloud) and s.meta["n_nonfinite"] == 0


def test_registry_loads_generic_shapes_and_adds_missing_resolution(voxel_ds):
    assert {"generic-shapes-rgb", "generic-shapes-occ", "generic-shapes-rgbd", "2d-generic-shapes"} <= set(
        list_datasets()
    )
    root = voxel_ds.parent
    rgb = load_dataset("generic-shapes-rgb", "train", root=root, resolution=32)
    occ = load_dataset("generic-shapes-occ", "train", root=root, resolution=32)
    assert rgb[0]["x"].shape == (3, 32, 32, 32) and occ[0]["x"].shape == (1, 32, 32, 32)
    assert (rgb[0]["occ"] == occ[0]["x"]).all()
    from dlp3d.core.data.readers import MissingResolutionError

    with pytest.raises(MissingResolutionError, match="--resolution 8"):
        load_dataset("generic-shapes-occ", "val", root=root, resolution=8, generate_missing=False)
    ds = load_dataset("generic-shapes-occ", "val", root=root, resolution=8)  # generated on demand
    assert ds[0]["x"].shape == (1, 8, 8, 8)
    assert get_dataset_spec("generic-shapes-rgb").kind == "voxels"


# ------------------------------------------------------------------------------------------ RGB-D
def _objects(meta):
    return [
        ObjectSpec(
            o["label"],
            o["shape"],
            o["size"],
            np.array(o["scale"]),
            o["yaw"],
            np.array(o["position"]),
            np.array(o["color"]),
        )
        for o in meta["objects"]
    ]


def test_rendered_rgbd_backprojects_onto_the_true_surfaces(rng):
    cfg = GenericShapesRGBDConfig()
    cfg.camera.image_size = 96
    views, meta = render_generic_scene(np.random.default_rng(11), cfg)
    res = backproject(views.depth[0], views.K[0], views.T_wc[0], views.rgb[0], views.labels[0])
    assert set(np.unique(views.labels[0]).tolist()) == set(range(-1, meta["n_objects"] + 1))
    for o in _objects(meta):
        pts = res.cloud.points[res.cloud.labels == o.label]
        d, _ = cKDTree(sample_object_surface(o, 20_000, rng)).query(pts)
        assert np.median(d) < 2e-3, o.shape  # millimetres, at ~1 cm pixels: K and T_wc are consistent
    # invalid depth exactly where there is no surface
    assert np.array_equal(views.depth[0] > 0, views.labels[0] >= 0)


@pytest.fixture(scope="module")
def rgbd_ds(tmp_path_factory):
    d = tmp_path_factory.mktemp("gsr") / "generic-shapes-rgbd"
    cfg = GenericShapesRGBDConfig(count=3, seed=2)
    cfg.camera.n_views, cfg.camera.image_size = 2, 48
    generate_generic_shapes_rgbd(d, cfg, progress=False)
    return d, cfg


def test_generic_shapes_rgbd_deterministic_every_object_visible(rgbd_ds, tmp_path):
    d, cfg = rgbd_ds
    m = read_manifest(d)
    assert m["n_views"] == 2 and m["image_size"] == [48, 48] and len(m["cameras"]) == 2
    d2 = tmp_path / "again"
    generate_generic_shapes_rgbd(d2, cfg, progress=False)
    assert _files(read_manifest(d2)) == _files(m)
    for name in m["samples"]["files"]:
        s = read_rgbd_sample(d / "samples" / name)
        k = s.meta["n_objects"]
        assert set(np.unique(s.labels).tolist()) >= set(range(k + 1))
        assert s.depth.shape == (2, 48, 48) and (s.depth[s.labels < 0] == 0).all()
    ds = load_dataset("generic-shapes-rgbd", "train", root=d.parent, resolution=48)
    assert ds[0]["x"].shape == (2, 4, 48, 48)
    from dlp3d.core.data.readers import MissingResolutionError

    with pytest.raises(MissingResolutionError, match="--image-size 64"):
        load_dataset("generic-shapes-rgbd", "train", root=d.parent, resolution=64)


def test_2d_generic_shapes_flat_plates_at_their_heights(tmp_path):
    cfg = Shapes2DConfig(count=3, seed=4)
    d = generate_2d_generic_shapes(tmp_path / "2d-generic-shapes", cfg, progress=False)
    m = read_manifest(d)
    d_again = generate_2d_generic_shapes(tmp_path / "again", cfg, progress=False)
    assert _files(read_manifest(d_again)) == _files(m)
    for name in m["samples"]["files"]:
        s = read_rgbd_sample(d / "samples" / name)
        assert set(np.unique(s.labels).tolist()) >= set(range(s.meta["n_objects"] + 1))
        res = backproject(s.depth[0], s.K[0], s.T_wc[0], labels=s.labels[0])
        for o in s.meta["objects"]:
            z = res.cloud.points[res.cloud.labels == o["label"], 2]
            top = o["position"][2] + cfg.thickness
            assert np.median(np.abs(z - top)) < 1e-3, o  # the visible face is the plate's top
    s0 = load_dataset("2d-generic-shapes", "test", root=tmp_path)[0]
    assert s0["x"].shape == (4, 64, 64) and s0["labels"].shape == (64, 64)


def test_cli_generates_generic_shapes(tmp_path):
    from dlp3d.eval.cli import main

    rc = main(
        ["data", "generic-shapes", "--n", "3", "--resolution", "8", "--root", str(tmp_path), "--no-progress"]
    )
    assert rc == 0
    m = json.loads((tmp_path / "generic-shapes" / "manifest.json").read_text())
    assert m["count"] == 3 and list(m["grids"]) == ["8x8x8"]
    from dlp3d.eval.cli import build_parser

    args = build_parser().parse_args(
        ["data", "generic-shapes-rgbd", "--count", "5", "--image-size", "128", "--views", "2", "--seed", "3"]
    )
    assert (args.count, args.image_size, args.views, args.seed) == (5, 128, 2, 3)
    assert args._dataset == "generic-shapes-rgbd"


@pytest.mark.slow
def test_closer_camera_makes_the_objects_larger(tmp_path):
    """``camera_distance`` / ``camera_elevation`` reach the renderer and the manifest; a closer camera gives
    the objects a larger share of the pixels (the framing experiment of docs/EVALUATION.md, whose close
    framing, 0.62 m at 62 degrees, is the default)."""
    import json

    import numpy as np

    from dlp3d.core.data.registry import get_dataset_spec, load_dataset

    spec = get_dataset_spec("generic-shapes-rgbd")
    share = {}
    for name, kw in [("far", {"camera_distance": 1.0, "camera_elevation": 50.0}), ("close", {})]:
        root = tmp_path / name
        spec.generate(root, count=10, seed=0, image_size=32, progress=False, **kw)
        manifest = json.loads((root / "generic-shapes-rgbd" / "manifest.json").read_text())
        assert f'"distance": {kw.get("camera_distance", 0.62)}' in json.dumps(manifest)
        ds = load_dataset("generic-shapes-rgbd", "train", root=root)
        share[name] = np.mean([float((ds[i]["labels"] >= 1).float().mean()) for i in range(len(ds))])
    assert share["close"] > 1.5 * share["far"]
