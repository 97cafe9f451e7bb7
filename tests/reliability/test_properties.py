"""Property-based tests (hypothesis): the voxeliser, the point-cloud and depth loaders and the K-means prior
on arbitrary inputs — empty, NaN/inf, huge values, many points — never crash and keep their invariants."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dlp3d.core.geometry import PointCloud, backproject, read_ply, voxelize, write_ply
from dlp3d.core.io import CorruptFileError
from dlp3d.core.models.voxel.priors import kmeans_prior_occ, kmeans_prior_rgb

SETTINGS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

# floats including NaN, ±inf and values far outside any box
wild_floats = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.sampled_from(
    [0.0, 0.5, -0.5, 0.999999, 1.0, -1.0, 1e300, -1e300]
)


@st.composite
def point_sets(draw, max_n=300):
    n = draw(st.integers(0, max_n))
    pts = draw(arrays(np.float64, (n, 3), elements=wild_floats))
    cols = draw(arrays(np.uint8, (n, 3)))
    return pts, cols


@SETTINGS
@given(point_sets(), st.sampled_from([1, 2, 5, (3, 4, 5)]), st.sampled_from(["occ", "rgb", "rgbo"]))
def test_voxelize_invariants_on_arbitrary_points(data, res, mode):
    pts, cols = data
    pmin, pmax = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    g = voxelize(pts, cols if mode != "occ" else None, pmin=pmin, pmax=pmax, resolution=res, mode=mode)
    finite = np.isfinite(pts).all(1)
    inside = finite & (pts >= pmin).all(1) & (pts < pmax).all(1)
    assert g.n_points == len(pts)
    assert g.n_nonfinite == int((~finite).sum())
    assert g.n_outside == int((finite & ~inside).sum())
    assert int(g.counts.sum()) == int(inside.sum())
    assert np.array_equal(g.occupancy, g.counts > 0)
    assert g.n_occupied == int(g.occupancy.sum())
    assert np.isfinite(g.grid).all() and g.grid.min() >= 0.0 and g.grid.max() <= 1.0
    if mode == "rgbo":
        assert np.array_equal(g.grid[3] > 0.5, g.occupancy)
    if mode in ("rgb", "rgbo"):
        # brute-force mean colour of each occupied voxel
        D, H, W = g.shape
        size = (pmax - pmin) / np.array([W, H, D])
        idx = np.floor((pts[inside] - pmin) / size).astype(int)
        for ix, iy, iz in idx[:20]:
            in_vox = (idx == [ix, iy, iz]).all(1)
            expect = cols[inside][in_vox].astype(np.float64).mean(0) / 255.0
            np.testing.assert_allclose(g.grid[:3, iz, iy, ix], expect, atol=1e-5)
        assert (g.grid[:3][:, ~g.occupancy] == 0).all()


def test_voxelize_many_points_counts():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(2_000_000, 3))
    g = voxelize(pts, None, pmin=[-1, -1, -1], pmax=[1, 1, 1], resolution=8, mode="occ")
    assert int(g.counts.sum()) == 2_000_000 and g.occupancy.all()


@SETTINGS
@given(
    arrays(np.float64, (6, 7), elements=wild_floats | st.floats(0.1, 5.0)),
    st.floats(10.0, 200.0),
)
def test_backproject_drops_exactly_the_invalid_depth(depth, f):
    K = np.array([[f, 0, 3.5], [0, f, 3.0], [0, 0, 1.0]])
    T = np.eye(4)
    res = backproject(depth, K, T)
    valid = np.isfinite(depth) & (depth > 0)
    assert res.n_pixels == depth.size and res.n_invalid == int((~valid).sum())
    assert np.array_equal(res.valid, valid)
    pts = res.cloud.points
    assert pts.shape == (int(valid.sum()), 3)
    # z-depth is preserved for every valid pixel (identity extrinsics), whatever its magnitude
    np.testing.assert_allclose(pts[:, 2], depth[valid], rtol=1e-12)


@SETTINGS
@given(point_sets(max_n=50), st.booleans(), st.data())
def test_ply_roundtrip_and_truncation(tmp_path_factory, data, binary, d):
    pts, cols = data
    pts = np.nan_to_num(pts, nan=0.0, posinf=1e6, neginf=-1e6).clip(-1e6, 1e6)
    labels = np.arange(len(pts), dtype=np.int64) % 5
    path = tmp_path_factory.mktemp("ply") / "c.ply"
    write_ply(path, PointCloud(pts, cols, labels), binary=binary)
    cloud = read_ply(path)
    np.testing.assert_allclose(cloud.points, pts, rtol=1e-6, atol=1e-6)
    assert cloud.colors is not None and cloud.colors.shape == (len(pts), 3)
    assert np.array_equal(cloud.labels, labels)
    if len(pts) > 0:
        raw = path.read_bytes()
        cut = d.draw(st.integers(1, len(raw) - 1))
        header_end = raw.find(b"end_header")
        if cut > header_end + len(b"end_header\n") + 1:  # cut inside the body: the data is incomplete
            path.write_bytes(raw[:cut])
            try:
                got = read_ply(path)
            except CorruptFileError as e:
                assert str(path) in str(e)
            else:  # an ascii file cut after a complete line is a valid shorter file only if counts match
                assert len(got) == len(pts)


@st.composite
def sparse_rgb_grids(draw):
    B = draw(st.integers(1, 3))
    D, H, W = (draw(st.integers(2, 8)) for _ in range(3))
    g = torch.Generator().manual_seed(draw(st.integers(0, 2**31 - 1)))
    frac = draw(st.sampled_from([0.0, 0.001, 0.05, 0.5, 1.0]))
    occ = (torch.rand(B, 1, D, H, W, generator=g) < frac).float()
    kind = draw(st.sampled_from(["random", "black", "white", "one-colour"]))
    if kind == "random":
        rgb = torch.rand(B, 3, D, H, W, generator=g)
    elif kind == "black":
        rgb = torch.zeros(B, 3, D, H, W)
    elif kind == "white":
        rgb = torch.ones(B, 3, D, H, W)
    else:
        rgb = torch.tensor([0.9, 0.1, 0.2]).view(1, 3, 1, 1, 1).expand(B, 3, D, H, W).clone()
    return rgb * occ, occ


def _check_proposals(p, B, K):
    assert p.kp.shape == (B, K, 3) and p.cov.shape == (B, K, 3, 3)
    assert torch.isfinite(p.kp).all() and torch.isfinite(p.cov).all()
    assert p.kp.abs().max() <= 1.0 + 1e-5
    assert torch.allclose(p.cov, p.cov.transpose(-1, -2), atol=1e-6)
    assert (torch.linalg.eigvalsh(p.cov.double()) > 0).all()


@SETTINGS
@given(sparse_rgb_grids(), st.sampled_from([1, 4, 16]))
def test_kmeans_prior_rgb_on_arbitrary_grids(grid, K):
    rgb, occ = grid
    gen = torch.Generator().manual_seed(0)
    p = kmeans_prior_rgb(rgb, occ, K, iters=3, n_keep=64, n_samp=32, generator=gen)
    _check_proposals(p, rgb.shape[0], K)


@SETTINGS
@given(sparse_rgb_grids(), st.sampled_from([1, 4, 16]))
def test_kmeans_prior_occ_on_arbitrary_grids(grid, K):
    _, occ = grid
    p = kmeans_prior_occ(occ, K, iters=3, n_keep=64, n_samp=32, generator=torch.Generator().manual_seed(0))
    _check_proposals(p, occ.shape[0], K)


@pytest.mark.parametrize("shape", [(1, 4, 8, 8, 8), (1, 3, 8, 8), (3, 8, 8, 8)])
def test_kmeans_prior_rejects_wrong_shapes(shape):
    with pytest.raises(ValueError, match=r"expected a voxel tensor \[B, 3, D, H, W\]"):
        kmeans_prior_rgb(torch.zeros(shape), None, 4)
