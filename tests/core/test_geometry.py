"""Geometry: back-projection, fusion, cropping, voxelisation, coordinates, PLY I/O."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree

from dlp3d.core.geometry import (
    PointCloud,
    backproject,
    crop_to_box,
    fuse_views,
    grid_to_points,
    index_to_normalized,
    intrinsics_from_fovy,
    majority_vote,
    normalized_to_world,
    project,
    read_ply,
    voxel_centers,
    voxelize,
    world_to_normalized,
    write_ply,
)
from dlp3d.core.io import CorruptFileError


# ------------------------------------------------------------------------------------------ cameras
def _look_at_T(pos, target) -> np.ndarray:
    """Camera-to-world, OpenCV axes (x right, y down, z forward), world up = +z."""
    z = np.asarray(target, float) - np.asarray(pos, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = pos
    return T


def _rays(K, T, H, W):
    v, u = np.mgrid[0:H, 0:W]
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)  # z = 1
    return d_cam @ T[:3, :3].T, T[:3, 3]


def _render_box_depth(K, T, H, W, lo, hi):
    """Analytic z-depth of an axis-aligned box (slab method) and of the plane z = 0 behind it."""
    dirs, o = _rays(K, T, H, W)
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (np.asarray(lo) - o) / dirs
        t2 = (np.asarray(hi) - o) / dirs
    tmin = np.minimum(t1, t2).max(-1)
    tmax = np.maximum(t1, t2).min(-1)
    hit = (tmax >= tmin) & (tmin > 0)
    t_plane = -o[2] / dirs[..., 2]
    depth = np.where(hit, tmin, np.where(t_plane > 0, t_plane, np.nan))  # z-depth == t since d_cam.z = 1
    return depth, hit


def test_backproject_plane_recovers_its_height_within_one_voxel():
    H, W = 48, 64
    K = intrinsics_from_fovy(50.0, H, W)
    T = _look_at_T([0.1, -0.7, 0.6], [0.0, 0.0, 0.0])
    dirs, o = _rays(K, T, H, W)
    z_plane = 0.004
    depth = (z_plane - o[2]) / dirs[..., 2]
    assert np.all(depth > 0)
    res = backproject(depth, K, T)
    assert res.n_invalid == 0 and len(res.cloud) == H * W
    np.testing.assert_allclose(res.cloud.points[:, 2], z_plane, atol=1e-9)
    pmin, pmax = np.array([-1.0, -1.0, -0.05]), np.array([1.0, 1.0, 0.15])
    g = voxelize(res.cloud, pmin=pmin, pmax=pmax, resolution=(20, 32, 32), mode="occ")
    # z = 0.004 lies in layer d = floor(0.054 / 0.01) = 5; every occupied voxel is in that layer
    d_idx = g.occupied_indices()[:, 0]
    assert set(d_idx.tolist()) == {5}


def test_backproject_box_recovers_surface_within_one_voxel():
    H, W = 96, 96
    K = intrinsics_from_fovy(45.0, H, W)
    T = _look_at_T([0.45, -0.55, 0.5], [0.0, 0.0, 0.05])
    lo, hi = np.array([-0.06, -0.04, 0.0]), np.array([0.05, 0.07, 0.09])
    depth, hit = _render_box_depth(K, T, H, W, lo, hi)
    res = backproject(depth, K, T, labels=hit.astype(np.int64))
    box_pts = res.cloud.points[res.cloud.labels == 1]
    assert len(box_pts) > 300
    # every box point lies on the box surface
    inside = np.all((box_pts >= lo - 1e-9) & (box_pts <= hi + 1e-9), 1)
    on_face = np.min(np.minimum(np.abs(box_pts - lo), np.abs(box_pts - hi)), 1) < 1e-9
    assert inside.all() and on_face.all()
    # voxelised, every occupied voxel is within one voxel of the true (densely sampled) surface's voxels
    pmin, pmax, N = np.array([-0.1, -0.1, -0.01]), np.array([0.1, 0.1, 0.11]), 24
    g = voxelize(box_pts, pmin=pmin, pmax=pmax, resolution=N, mode="occ")
    u = np.linspace(0, 1, 120)
    a, b = np.meshgrid(u, u)
    faces = []
    for ax in range(3):
        o1, o2 = [i for i in range(3) if i != ax]
        for val in (lo[ax], hi[ax]):
            f = np.zeros((a.size, 3))
            f[:, ax] = val
            f[:, o1] = lo[o1] + a.ravel() * (hi[o1] - lo[o1])
            f[:, o2] = lo[o2] + b.ravel() * (hi[o2] - lo[o2])
            faces.append(f)
    truth = voxelize(np.concatenate(faces), pmin=pmin, pmax=pmax, resolution=N, mode="occ").occupancy
    assert g.n_occupied > 50
    assert not np.any(g.occupancy & ~binary_dilation(truth, iterations=1))


def test_backproject_invalid_depth_dropped_and_counted_and_project_roundtrip():
    H, W = 8, 10
    K = intrinsics_from_fovy(60.0, H, W)
    T = _look_at_T([0, -1.0, 0.5], [0, 0, 0])
    depth = np.full((H, W), 1.5)
    depth[0, 0], depth[1, 2], depth[3, 3], depth[4, 4], depth[5, 5] = np.nan, np.inf, -np.inf, 0.0, -0.2
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[2, 3] = [255, 0, 0]
    res = backproject(torch.from_numpy(depth), K, T, rgb=rgb)
    assert res.n_invalid == 5 and len(res.cloud) == H * W - 5
    assert not res.valid[0, 0] and res.valid[2, 3]
    uv, z = project(res.cloud.points, K, T)
    vv, uu = np.nonzero(res.valid)
    np.testing.assert_allclose(uv, np.stack([uu, vv], 1), atol=1e-9)
    np.testing.assert_allclose(z, 1.5, atol=1e-12)
    # colour of pixel (row 2, col 3) travels with its point
    k = np.flatnonzero((vv == 2) & (uu == 3))[0]
    np.testing.assert_allclose(res.cloud.colors[k], [1, 0, 0])


def test_camera_input_errors_name_the_input():
    K = intrinsics_from_fovy(60.0, 4, 4)
    with pytest.raises(ValueError, match="depth"):
        backproject(np.ones((2, 4, 4)), K, np.eye(4))
    with pytest.raises(ValueError, match="K"):
        backproject(np.ones((4, 4)), np.eye(4), np.eye(4))
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(ValueError, match="T_wc"):
        backproject(np.ones((4, 4)), K, T)
    with pytest.raises(ValueError, match="rgb"):
        backproject(np.ones((4, 4)), K, np.eye(4), rgb=np.zeros((4, 5, 3)))


def test_two_view_fusion_of_rendered_scene_lines_up():
    """Renders one MuJoCo scene from two cameras 60 degrees apart, fuses, and checks the clouds agree."""
    from dlp3d.core.data.synthetic.generic_shapes_rgbd import GenericShapesRGBDConfig, render_generic_scene

    cfg = GenericShapesRGBDConfig()
    cfg.camera.n_views, cfg.camera.image_size = 6, 96
    views, meta = render_generic_scene(np.random.default_rng(3), cfg)
    sel = [0, 1]
    cloud, n_invalid = fuse_views(
        [views.depth[v] for v in sel],
        [views.K[v] for v in sel],
        [views.T_wc[v] for v in sel],
        rgbs=[views.rgb[v] for v in sel],
        labels=[views.labels[v] for v in sel],
    )
    n0 = int((views.depth[0] > 0).sum())
    assert len(cloud) + n_invalid == 2 * 96 * 96
    p0, p1 = cloud.points[:n0], cloud.points[n0:]
    l0, l1 = cloud.labels[:n0], cloud.labels[n0:]
    # the table top comes out at z = 0 from both views (a few table points are on its 2 cm thick sides)
    for p, lab in ((p0, l0), (p1, l1)):
        z = p[lab == 0, 2]
        assert len(z) > 1000 and np.median(np.abs(z)) < 1e-4 and np.mean(np.abs(z) < 1e-3) > 0.9
    # table points of view 1 are close to view 0's cloud (pixel footprint ~1 cm at this distance)
    d, _ = cKDTree(p0).query(p1[l1 == 0])
    assert np.median(d) < 5e-3
    # each object's points from both views are within 1.5 cm of the other view's points of that object
    for k in range(1, meta["n_objects"] + 1):
        a, b = p0[l0 == k], p1[l1 == k]
        if len(a) < 20 or len(b) < 20:
            continue
        d, _ = cKDTree(a).query(b)
        assert np.median(d) < 0.015, k


# ------------------------------------------------------------------------------------------ voxelisation
BOX_MIN, BOX_MAX = np.array([0.0, 0.0, 0.0]), np.array([2.0, 2.0, 2.0])


def test_voxelize_exact_occupancy_and_mean_colours():
    pts = np.array(
        [
            [0.1, 0.1, 0.1],  # voxel (d,h,w) = (0,0,0)
            [0.9, 0.9, 0.9],  # (0,0,0)
            [1.5, 0.2, 0.3],  # x high -> w = 1: (0,0,1)
            [0.5, 1.5, 0.5],  # y high -> h = 1: (0,1,0)
            [0.5, 0.5, 1.5],  # z high -> d = 1: (1,0,0)
            [1.0, 1.0, 1.0],  # exactly on a boundary -> (1,1,1)
        ]
    )
    cols = np.array(
        [[1, 0, 0], [0, 0, 1], [0, 1, 0], [0.2, 0.4, 0.6], [1, 1, 1], [0.5, 0.5, 0.5]], np.float32
    )
    g = voxelize(pts, cols, pmin=BOX_MIN, pmax=BOX_MAX, resolution=2, mode="rgbo")
    assert g.grid.shape == (4, 2, 2, 2) and g.grid.dtype == np.float32
    occ = np.zeros((2, 2, 2), bool)
    occ[0, 0, 0] = occ[0, 0, 1] = occ[0, 1, 0] = occ[1, 0, 0] = occ[1, 1, 1] = True
    np.testing.assert_array_equal(g.occupancy, occ)
    np.testing.assert_array_equal(g.grid[3], occ.astype(np.float32))
    np.testing.assert_allclose(g.grid[:3, 0, 0, 0], [0.5, 0, 0.5])
    np.testing.assert_allclose(g.grid[:3, 0, 0, 1], [0, 1, 0])
    np.testing.assert_allclose(g.grid[:3, 0, 1, 0], [0.2, 0.4, 0.6], rtol=1e-6)
    np.testing.assert_allclose(g.grid[:3, 1, 0, 0], [1, 1, 1])
    np.testing.assert_allclose(g.grid[:3, 1, 1, 1], [0.5, 0.5, 0.5])
    assert np.all(g.grid[:3, ~occ] == 0)  # empty voxels are RGB 0
    assert g.counts[0, 0, 0] == 2 and g.counts.sum() == 6
    assert g.stats() == {"n_points": 6, "n_nonfinite": 0, "n_outside": 0, "n_occupied": 5}
    # rgb mode: same colours, no occupancy channel; occ mode: only occupancy
    rgb = voxelize(
        pts, (cols * 255).round().astype(np.uint8), pmin=BOX_MIN, pmax=BOX_MAX, resolution=2, mode="rgb"
    )
    assert rgb.grid.shape == (3, 2, 2, 2)
    np.testing.assert_allclose(rgb.grid[:, 0, 0, 0], [0.5, 0, 0.5], atol=1 / 255)
    o = voxelize(pts, pmin=BOX_MIN, pmax=BOX_MAX, resolution=2, mode="occ")
    np.testing.assert_array_equal(o.grid[0], occ.astype(np.float32))


def test_voxelize_nonfinite_and_outside_points_are_dropped_and_counted():
    pts = np.array(
        [
            [0.5, 0.5, 0.5],
            [np.nan, 0.5, 0.5],
            [0.5, np.inf, 0.5],
            [0.5, 0.5, -np.inf],
            [2.0, 0.5, 0.5],  # exactly on pmax: outside
            [-1e-9, 0.5, 0.5],  # just below pmin: outside
            [0.5, 0.5, 7.0],  # above: outside (not clamped onto the top face)
            [1e300, 0.5, 0.5],  # huge, finite: outside
            [np.nextafter(2.0, 0.0), 0.5, 0.5],  # just inside pmax: last voxel
        ]
    )
    cols = np.full((len(pts), 3), 0.25, np.float32)
    g = voxelize(pts, cols, pmin=BOX_MIN, pmax=BOX_MAX, resolution=4)
    assert g.stats() == {"n_points": 9, "n_nonfinite": 3, "n_outside": 4, "n_occupied": 2}
    assert g.occupancy[1, 1, 1] and g.occupancy[1, 1, 3]
    assert not g.occupancy[3].any()  # the z = 7 point was not clamped into the top layer
    c = crop_to_box(PointCloud(pts, cols), BOX_MIN, BOX_MAX)
    assert (len(c.cloud), c.n_nonfinite, c.n_outside) == (2, 3, 4)


def test_voxelize_empty_input():
    g = voxelize(
        np.zeros((0, 3)),
        np.zeros((0, 3), np.uint8),
        np.zeros(0, np.int64),
        pmin=BOX_MIN,
        pmax=BOX_MAX,
        resolution=(2, 3, 4),
    )
    assert g.grid.shape == (4, 2, 3, 4) and not g.grid.any()
    assert g.stats() == {"n_points": 0, "n_nonfinite": 0, "n_outside": 0, "n_occupied": 0}
    assert (g.labels == -1).all()
    assert len(grid_to_points(g)) == 0


def test_voxelize_input_validation():
    with pytest.raises(ValueError, match="points"):
        voxelize(np.zeros((5, 2)), pmin=BOX_MIN, pmax=BOX_MAX, resolution=2, mode="occ")
    with pytest.raises(ValueError, match="colors"):
        voxelize(np.zeros((5, 3)), pmin=BOX_MIN, pmax=BOX_MAX, resolution=2, mode="rgb")
    with pytest.raises(ValueError, match="colors"):
        voxelize(np.zeros((5, 3)), np.full((5, 3), 2.0), pmin=BOX_MIN, pmax=BOX_MAX, resolution=2)
    with pytest.raises(ValueError, match="pmin < pmax"):
        voxelize(np.zeros((5, 3)), pmin=BOX_MAX, pmax=BOX_MIN, resolution=2, mode="occ")
    with pytest.raises(ValueError, match="labels"):
        voxelize(
            np.zeros((5, 3)), labels=np.zeros(4, int), pmin=BOX_MIN, pmax=BOX_MAX, resolution=2, mode="occ"
        )


def test_majority_vote_labels():
    pts = np.array([[0.1] * 3, [0.2] * 3, [0.3] * 3, [1.5, 0.1, 0.1], [1.6, 0.1, 0.1], [0.1, 0.1, 1.5]])
    lab = np.array([2, 1, 2, 3, 1, 0])
    g = voxelize(pts, labels=lab, pmin=BOX_MIN, pmax=BOX_MAX, resolution=2, mode="occ")
    assert g.labels.dtype == np.int64
    assert g.labels[0, 0, 0] == 2  # 2 votes against 1
    assert g.labels[0, 0, 1] == 1  # tie 3 vs 1 -> smallest label
    assert g.labels[1, 0, 0] == 0
    assert (g.labels[~g.occupancy] == -1).all()
    out = majority_vote(np.array([5, 5, 5, 0]), np.array([-1, 4, 4, 7]), 6)
    np.testing.assert_array_equal(out, [7, -1, -1, -1, -1, 4])


def test_grid_to_points_inverse_roundtrip(rng):
    pts = rng.uniform(0, 2, size=(3000, 3))
    cols = rng.integers(0, 256, size=(3000, 3)).astype(np.uint8)
    g = voxelize(pts, cols, rng.integers(0, 4, 3000), pmin=BOX_MIN, pmax=BOX_MAX, resolution=(4, 5, 6))
    back = grid_to_points(g)
    assert len(back) == g.n_occupied
    g2 = voxelize(back, pmin=BOX_MIN, pmax=BOX_MAX, resolution=(4, 5, 6))
    np.testing.assert_array_equal(g2.occupancy, g.occupancy)
    np.testing.assert_allclose(g2.grid, g.grid, atol=1e-6)
    np.testing.assert_array_equal(g2.labels, g.labels)
    # raw RGB grid needs explicit occupancy
    with pytest.raises(ValueError, match="occupancy"):
        grid_to_points(g.grid[:3], BOX_MIN, BOX_MAX)
    assert len(grid_to_points(g.grid[:3], BOX_MIN, BOX_MAX, occupancy=g.occupancy)) == g.n_occupied


def test_torch_inputs_accepted(rng):
    pts = rng.uniform(0, 2, size=(500, 3))
    cols = rng.uniform(0, 1, size=(500, 3))
    a = voxelize(
        torch.from_numpy(pts), torch.from_numpy(cols).float(), pmin=torch.zeros(3), pmax=BOX_MAX, resolution=4
    )
    b = voxelize(pts, cols, pmin=BOX_MIN, pmax=BOX_MAX, resolution=4)
    np.testing.assert_allclose(a.grid, b.grid, atol=1e-6)
    assert a.to_torch().shape == (4, 4, 4, 4)


def test_voxelize_200k_points_64_cubed_is_fast(rng):
    pts = rng.uniform(-0.5, 0.5, size=(200_000, 3))
    cols = rng.integers(0, 256, size=(200_000, 3)).astype(np.uint8)
    voxelize(pts, cols, pmin=[-0.5] * 3, pmax=[0.5] * 3, resolution=64)
    wall, cpu = [], []
    for _ in range(5):
        t, c = time.perf_counter(), time.process_time()
        voxelize(pts, cols, pmin=[-0.5] * 3, pmax=[0.5] * 3, resolution=64)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    # target: well under 100 ms (about 35 ms of CPU here; bench/bench_voxelize.py reports it). CPU time is
    # what this process spent, robust to a machine shared by many processes; the wall bound is a loose guard.
    assert min(cpu) < 0.1, cpu
    assert min(wall) < 0.5, wall


# ------------------------------------------------------------------------------------------ coordinates
def test_normalised_coordinates_follow_grid_sample_convention():
    D, H, W = 4, 5, 6
    pmin, pmax = np.array([-0.3, 0.0, 1.0]), np.array([0.3, 0.5, 1.8])
    centres = voxel_centers(pmin, pmax, (D, H, W))
    n = world_to_normalized(centres, pmin, pmax)
    np.testing.assert_allclose(n[2, 3, 4], [(2 * 4 + 1) / W - 1, (2 * 3 + 1) / H - 1, (2 * 2 + 1) / D - 1])
    np.testing.assert_allclose(normalized_to_world(n, pmin, pmax), centres, atol=1e-12)
    np.testing.assert_allclose(index_to_normalized([[2, 3, 4]], (D, H, W)), n[2, 3, 4][None])
    # the centres voxelise back to their own voxel
    g = voxelize(centres.reshape(-1, 3), pmin=pmin, pmax=pmax, resolution=(D, H, W), mode="occ")
    assert g.occupancy.all() and (g.counts == 1).all()
    # grid_sample at a voxel's normalised centre (x, y, z order) reads exactly that voxel
    vol = torch.zeros(1, 1, D, H, W)
    vol[0, 0, 2, 3, 4] = 1.0
    q = torch.tensor(n[2, 3, 4], dtype=torch.float32).view(1, 1, 1, 1, 3)
    assert F.grid_sample(vol, q, align_corners=False).item() == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------ PLY
@pytest.mark.parametrize("binary", [True, False])
def test_ply_roundtrip_with_labels(tmp_path, rng, binary):
    pts = rng.normal(size=(257, 3)).astype(np.float32)
    cols = rng.integers(0, 256, size=(257, 3)).astype(np.uint8)
    lab = rng.integers(-1, 9, size=257)
    path = write_ply(tmp_path / "a.ply", PointCloud(pts, cols, lab), binary=binary)
    c = read_ply(path)
    np.testing.assert_array_equal(c.points.astype(np.float32), pts)
    np.testing.assert_array_equal(c.colors_uint8(), cols)
    np.testing.assert_array_equal(c.labels, lab)
    c2 = read_ply(write_ply(tmp_path / "b.ply", PointCloud(pts)))
    assert c2.colors is None and c2.labels is None


def test_ply_corrupt_and_truncated_files_raise(tmp_path, rng):
    pts = rng.normal(size=(100, 3))
    for binary in (True, False):
        p = write_ply(tmp_path / f"t{binary}.ply", PointCloud(pts, labels=np.zeros(100, int)), binary=binary)
        data = p.read_bytes()
        p.write_bytes(data[: len(data) - 300])
        with pytest.raises(CorruptFileError, match="truncated"):
            read_ply(p)
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a ply file at all\n")
    with pytest.raises(CorruptFileError):
        read_ply(bad)
    with pytest.raises(FileNotFoundError):
        read_ply(tmp_path / "missing.ply")
    with pytest.raises(ValueError, match="NaN"):
        write_ply(tmp_path / "n.ply", PointCloud(np.array([[np.nan, 0, 0]])))
