"""UW RGB-D Scenes v2 loader + tabletop rearrangement, on a tiny scene written in the real format
(``pc/NN.ply`` coloured cloud + ``pc/NN.label``: the point count, then one integer label per point)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dlp3d.core.data.external import uw_rgbd_scenes as uw
from dlp3d.core.data.format import read_manifest, read_voxel_sample, verify_dataset
from dlp3d.core.data.readers import VoxelDataset
from dlp3d.core.geometry import PointCloud, write_ply
from dlp3d.core.io import CorruptFileError

TABLE, WALL, MUG, BOWL = 9, 10, 4, 1  # raw UW-style label ids


def _box_surface(rng, lo, hi, n):
    p = rng.uniform(lo, hi, size=(n, 3))
    ax = rng.integers(0, 3, n)
    side = rng.integers(0, 2, n)
    p[np.arange(n), ax] = np.where(side == 1, np.asarray(hi)[ax], np.asarray(lo)[ax])
    return p


def _scene(rng, R, t):
    """Canonical scene (table top z = 0, 1.2 x 0.8 m) mapped into a tilted raw frame ``x_raw = R x + t``."""
    tab = np.stack(
        [rng.uniform(-0.6, 0.6, 14000), rng.uniform(-0.4, 0.4, 14000), -np.abs(rng.normal(0, 0.002, 14000))],
        1,
    )
    wall = np.stack([rng.uniform(-1.5, 1.5, 6000), np.full(6000, 0.9), rng.uniform(-0.8, 1.5, 6000)], 1)
    mug = _box_surface(rng, [-0.35, -0.2, 0.0], [-0.25, -0.1, 0.1], 1500)
    # one label, two pieces 30 cm apart: the 2 cm components split them into two objects
    bowl = np.concatenate(
        [
            _box_surface(rng, [0.1, 0.0, 0.0], [0.25, 0.15, 0.06], 1500),
            _box_surface(rng, [0.3, -0.3, 0.0], [0.4, -0.2, 0.05], 900),
        ]
    )
    crumbs = rng.uniform([0.5, 0.3, 0.0], [0.52, 0.32, 0.01], size=(40, 3))  # < 500 points: dropped
    pts = np.concatenate([tab, wall, mug, bowl, crumbs])
    lab = np.concatenate(
        [
            np.full(len(tab), TABLE),
            np.full(len(wall), WALL),
            np.full(len(mug), MUG),
            np.full(len(bowl), BOWL),
            np.full(len(crumbs), MUG),
        ]
    )
    col = np.zeros((len(pts), 3), np.uint8)
    col[lab == TABLE] = (150, 110, 70)
    col[lab == MUG] = (200, 30, 30)
    col[lab == BOWL] = (30, 30, 200)
    col[lab == WALL] = (220, 220, 220)
    return pts @ R.T + t, col, lab


def _write_uw(src, n_scenes=2, seed=0):
    rng = np.random.default_rng(seed)
    pc = src / "pc"
    pc.mkdir(parents=True)
    for s in range(n_scenes):
        R = Rotation.from_euler("xyz", [100 + 7 * s, 5, 30 * s], degrees=True).as_matrix()  # y-down-ish frame
        p, c, lab = _scene(rng, R, np.array([0.3, -1.0, 2.0]))
        write_ply(pc / f"{s + 1:02d}.ply", PointCloud(p, c), binary=s == 1)  # scene 01 ASCII
        (pc / f"{s + 1:02d}.label").write_text(f"{len(lab)}\n" + "\n".join(map(str, lab)) + "\n")
    return src


@pytest.fixture(scope="module")
def src(tmp_path_factory):
    return _write_uw(tmp_path_factory.mktemp("uw") / "rgbd-scenes-v2")


@pytest.mark.slow
def test_label_file_and_scene_reading(src):
    cloud = uw.read_uw_scene(src / "pc" / "01.ply", src / "pc" / "01.label")
    assert cloud.labels is not None and set(np.unique(cloud.labels)) == {TABLE, WALL, MUG, BOWL}
    assert cloud.colors is not None and len(cloud) == len(cloud.labels)


def test_segments_plane_frame_components(src):
    cfg = uw.UWScenesConfig()
    cloud = uw.read_uw_scene(src / "pc" / "02.ply", src / "pc" / "02.label")
    seg = uw.segment_scene(cloud, cfg, np.random.default_rng(0))
    assert seg.info["table_label"] == TABLE and seg.info["background_labels"] == [WALL]
    # the canonical table frame: table normal = +z (within a degree), top at z = 0, table flat
    n = np.linalg.svd(seg.table - seg.table.mean(0), full_matrices=False)[2][-1]
    assert np.degrees(np.arccos(abs(n[2]))) < 1.0
    assert abs(np.percentile(seg.table[:, 2], 98)) < 1e-6 and np.percentile(seg.table[:, 2], 2) > -0.01
    assert np.allclose(seg.uv_hi - seg.uv_lo, [1.2 * 0.96, 0.8 * 0.96], atol=0.03) or np.allclose(
        seg.uv_hi - seg.uv_lo, [0.8 * 0.96, 1.2 * 0.96], atol=0.03
    )
    # mug + the bowl label's two disconnected pieces = 3 objects; the 40-point crumbs are dropped
    assert len(seg.objects) == 3
    sizes = sorted(len(q) for q, _ in seg.objects)
    assert sizes == [900, 1500, 1500]
    for q, _ in seg.objects:  # objects stand on the table top, above it
        assert abs(q[:, 2].min()) < 0.01 and q[:, 2].max() > 0.03


def test_components_split_and_respect_labels():
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 0.05, (300, 3))
    b = a + [0.2, 0, 0]
    c = a + [0.001, 0, 0]  # touches a, but another label: never merged
    comp = uw.connected_components(np.concatenate([a, b, c]), np.repeat([1, 1, 2], 300), 0.02)
    assert len(np.unique(comp[:300])) == 1 and len(np.unique(comp[300:600])) == 1
    assert len({comp[0], comp[300], comp[600]}) == 3


def test_ransac_plane_exact():
    rng = np.random.default_rng(0)
    n_true = np.array([0.2, -0.3, 0.9])
    n_true /= np.linalg.norm(n_true)
    u, v = uw.make_plane_frame(n_true)
    pts = rng.uniform(-1, 1, (2000, 1)) * u + rng.uniform(-1, 1, (2000, 1)) * v + 0.5 * n_true
    pts = np.concatenate([pts, rng.uniform(-1, 1, (300, 3))])  # outliers
    n, d, inl = uw.fit_plane_ransac(pts, np.random.default_rng(3))
    assert abs(abs(n @ n_true) - 1) < 1e-9 and abs(abs(d) - 0.5) < 1e-9 and inl >= 2000
    assert np.allclose(np.cross(u, v), n_true) and abs(u @ v) < 1e-12


@pytest.mark.slow
def test_augmentations_collision_free_and_deterministic(src, tmp_path):
    cfg = uw.UWScenesConfig(resolutions=[16])
    out = uw.generate_rgbd_scenes_v2(tmp_path / "ds", src, cfg, progress=False)
    m = read_manifest(out)
    assert m["count"] == 2 * 5 and m["augmentations"] == 5 and verify_dataset(out) == 20
    assert set(m["splits"]["train"]).isdisjoint(m["splits"]["test"])
    seen = set()
    for i in range(10):
        s = read_voxel_sample(out / "vox_16x16x16" / f"{i:06d}.npz")
        assert s.meta["augmentation"] == i % 5 and s.meta["n_objects"] == 3
        assert {o["result"] for o in s.meta["objects"]} == {"placed"}
        boxes = [(np.array(o["position"]), o) for o in s.meta["objects"]]
        seen.add(tuple(np.round(boxes[0][0], 4)))
        assert set(np.unique(s.labels)) == {0, 1, 2, 3}
    assert len(seen) == 10  # every augmentation moves the objects differently
    # AABBs of the placed objects (from the stored cloud) do not overlap even when grown by 2 cm
    from dlp3d.core.geometry import read_ply

    for i in range(10):
        c = read_ply(out / "ply" / f"{i:06d}.ply")
        bx = [(c.points[c.labels == k].min(0), c.points[c.labels == k].max(0)) for k in (1, 2, 3)]
        for a in range(3):
            for b in range(a + 1, 3):
                amin, amax = bx[a][0] - 0.0199, bx[a][1] + 0.0199
                assert not (np.all(amax >= bx[b][0]) and np.all(bx[b][1] >= amin))
            assert bx[a][0][2] >= 0.003 - 1e-4  # clearance above the top
    # same seed -> identical bytes; the dataset reads back as voxels
    out2 = uw.generate_rgbd_scenes_v2(tmp_path / "ds2", src, cfg, progress=False)
    assert (out / "vox_16x16x16" / "000003.npz").read_bytes() == (
        out2 / "vox_16x16x16" / "000003.npz"
    ).read_bytes()
    ds = VoxelDataset(out, "train", resolution=16)
    x = ds[0]
    assert x["x"].shape == (3, 16, 16, 16) and x["occ"].sum() > 0 and int(x["labels"].max()) == 3
    # another resolution from the stored PLYs, on each scene's own box
    uw.add_cloud_resolutions(out, [8], progress=False)
    s8 = read_voxel_sample(out / "vox_8x8x8" / "000000.npz")
    s16 = read_voxel_sample(out / "vox_16x16x16" / "000000.npz")
    assert s8.meta["bounds"] == s16.meta["bounds"] and s8.meta["n_objects"] == 3


@pytest.mark.slow
def test_malformed_inputs(src, tmp_path):
    bad = tmp_path / "bad"
    (bad / "pc").mkdir(parents=True)
    ply = (src / "pc" / "01.ply").read_bytes()
    lab = (src / "pc" / "01.label").read_text()
    (bad / "pc" / "01.ply").write_bytes(ply)
    (bad / "pc" / "01.label").write_text(lab[: len(lab) // 2])  # truncated
    with pytest.raises(CorruptFileError, match="announces"):
        uw.read_uw_scene(bad / "pc" / "01.ply", bad / "pc" / "01.label")
    (bad / "pc" / "01.label").write_text(lab.replace("\n9\n", "\nnine\n", 1))
    with pytest.raises(CorruptFileError, match="non-integer"):
        uw.read_uw_scene(bad / "pc" / "01.ply", bad / "pc" / "01.label")
    (bad / "pc" / "01.label").write_text("3\n1\n2\n3\n")
    with pytest.raises(CorruptFileError, match="labels for a cloud"):
        uw.read_uw_scene(bad / "pc" / "01.ply", bad / "pc" / "01.label")
    (bad / "pc" / "01.ply").write_bytes(ply[: len(ply) // 3])
    with pytest.raises(CorruptFileError, match="PLY"):
        uw.read_uw_scene(bad / "pc" / "01.ply", bad / "pc" / "01.label")
    from dlp3d.core.data.registry import DatasetUnavailableError

    with pytest.raises(DatasetUnavailableError, match="external/rgbd-scenes-v2/pc"):
        uw.find_scenes(tmp_path / "nothing")
