"""On-disk dataset format: sparse voxel / RGB-D samples, manifest, integrity checks, Dataset readers."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dlp3d.core.data.format import (
    FORMAT_VERSION,
    dense_from_sparse,
    read_manifest,
    read_rgbd_sample,
    read_voxel_sample,
    sample_id,
    split_ids,
    verify_dataset,
    write_manifest,
    write_rgbd_sample,
    write_voxel_sample,
)
from dlp3d.core.data.readers import MissingResolutionError, RGBDDataset, VoxelDataset
from dlp3d.core.geometry import intrinsics_from_fovy, voxelize
from dlp3d.core.io import CorruptFileError

PMIN, PMAX = [0.0, 0.0, 0.0], [1.0, 1.0, 0.5]


def _grid(rng, n=400, res=(4, 8, 8)):
    p = rng.uniform([0, 0, 0], [1, 1, 0.5], size=(n, 3))
    c = rng.integers(0, 256, size=(n, 3)).astype(np.uint8)
    lab = rng.integers(0, 4, size=n)
    return voxelize(p, c, lab, pmin=PMIN, pmax=PMAX, resolution=res, mode="rgb")


def _voxel_dataset(tmp_path, rng, n=10, res=(4, 8, 8)):
    files = {}
    d = tmp_path / "ds"
    for i in range(n):
        files[f"{sample_id(i)}.npz"] = write_voxel_sample(
            d / "vox_4x8x8" / f"{sample_id(i)}.npz", _grid(rng, res=res), source=f"test {i}"
        )
    write_manifest(
        d,
        {
            "kind": "voxels",
            "name": "test-voxels",
            "count": n,
            "splits": split_ids(n),
            "workspace": {"pmin": PMIN, "pmax": PMAX},
            "grids": {"4x8x8": {"dir": "vox_4x8x8", "shape": list(res), "has_rgb": True, "files": files}},
        },
    )
    return d


def test_split_ids_80_10_10():
    s = split_ids(100)
    assert [len(s[k]) for k in ("train", "val", "test")] == [80, 10, 10]
    all_ids = s["train"] + s["val"] + s["test"]
    assert sorted(all_ids) == [sample_id(i) for i in range(100)] and len(set(all_ids)) == 100
    small = split_ids(5)
    assert len(small["val"]) == 1 and len(small["test"]) == 1 and len(small["train"]) == 3


def test_voxel_sample_roundtrip_is_exact(tmp_path, rng):
    g = _grid(rng)
    write_voxel_sample(tmp_path / "s.npz", g, source="unit", meta={"extra": 3})
    s = read_voxel_sample(tmp_path / "s.npz")
    assert s.shape == (4, 8, 8) and s.meta["source"] == "unit" and s.meta["extra"] == 3
    assert s.meta["format_version"] == FORMAT_VERSION and s.meta["grid_shape"] == [4, 8, 8]
    assert s.meta["bounds"] == {"pmin": PMIN, "pmax": PMAX}
    np.testing.assert_allclose(s.meta["voxel_size"], [1 / 8, 1 / 8, 0.5 / 4])
    assert s.meta["n_occupied"] == g.n_occupied
    rgb, occ, labels = dense_from_sparse(s)
    np.testing.assert_array_equal(occ[0] > 0, g.occupancy)
    np.testing.assert_array_equal(labels, g.labels)
    np.testing.assert_allclose(rgb, g.grid, atol=0.5 / 255 + 1e-6)  # uint8 rounding only
    assert np.all(rgb[:, ~g.occupancy] == 0)


def test_voxel_dataset_returns_the_contract_dict(tmp_path, rng):
    d = _voxel_dataset(tmp_path, rng)
    ds = VoxelDataset(d, "train", resolution=(4, 8, 8), channels="rgb")
    assert len(ds) == 8
    s = ds[3]
    assert set(s) == {"x", "occ", "labels", "index"}
    assert s["x"].shape == (3, 4, 8, 8) and s["x"].dtype == torch.float32
    assert s["occ"].shape == (1, 4, 8, 8) and set(s["occ"].unique().tolist()) <= {0.0, 1.0}
    assert s["labels"].shape == (4, 8, 8) and s["labels"].dtype == torch.int64
    assert s["index"] == 3
    assert ((s["labels"] >= 0) == (s["occ"][0] > 0)).all()
    o = VoxelDataset(d, "val", resolution=(4, 8, 8), channels="occ")[0]
    assert o["x"].shape == (1, 4, 8, 8) and torch.equal(o["x"], o["occ"])
    batch = torch.utils.data.default_collate([ds[0], ds[1]])
    assert batch["x"].shape == (2, 3, 4, 8, 8)
    with pytest.raises(MissingResolutionError, match="resolution 16x16x16"):
        VoxelDataset(d, "train", resolution=16)
    with pytest.raises(ValueError, match="split"):
        VoxelDataset(d, "training", resolution=(4, 8, 8))
    with pytest.raises(IndexError):
        ds[8]


def test_corrupt_and_truncated_sample_files_are_detected(tmp_path, rng):
    d = _voxel_dataset(tmp_path, rng)
    assert verify_dataset(d) == 10
    f = d / "vox_4x8x8" / "000000.npz"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF  # flip one byte
    f.write_bytes(bytes(data))
    ds = VoxelDataset(d, "train", resolution=(4, 8, 8))
    with pytest.raises(CorruptFileError, match="SHA-256"):
        ds[0]
    with pytest.raises(CorruptFileError, match="000000.npz"):
        verify_dataset(d)
    f.write_bytes(bytes(data[: len(data) // 3]))  # truncated: caught even without checksums
    ds_nover = VoxelDataset(d, "train", resolution=(4, 8, 8), verify=False)
    with pytest.raises(CorruptFileError, match="npz"):
        ds_nover[0]
    f.unlink()
    with pytest.raises(CorruptFileError, match="missing"):
        verify_dataset(d)


def test_sample_file_structure_checks(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, coords=np.zeros((3, 3), np.int16), labels=np.zeros(3, np.int16))
    with pytest.raises(CorruptFileError, match="meta"):
        read_voxel_sample(bad)
    meta = np.array(json.dumps({"format_version": FORMAT_VERSION + 1, "grid_shape": [2, 2, 2]}))
    np.savez(bad, coords=np.zeros((3, 3), np.int16), labels=np.zeros(3, np.int16), meta=meta)
    with pytest.raises(CorruptFileError, match="format_version"):
        read_voxel_sample(bad)
    meta = np.array(json.dumps({"format_version": FORMAT_VERSION, "grid_shape": [2, 2, 2]}))
    np.savez(bad, coords=np.full((3, 3), 5, np.int16), labels=np.zeros(3, np.int16), meta=meta)
    with pytest.raises(CorruptFileError, match="outside the grid"):
        read_voxel_sample(bad)
    np.savez(bad, coords=np.zeros((3, 3), np.int16), meta=meta)
    with pytest.raises(CorruptFileError, match="labels"):
        read_voxel_sample(bad)


def test_manifest_checksum_and_version(tmp_path):
    write_manifest(tmp_path, {"kind": "voxels", "splits": split_ids(10), "count": 10})
    m = read_manifest(tmp_path)
    assert m["format_version"] == FORMAT_VERSION and m["count"] == 10
    raw = json.loads((tmp_path / "manifest.json").read_text())
    raw["count"] = 11  # hand edit
    (tmp_path / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(CorruptFileError, match="checksum"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format_version": 1, "kind": ')
    with pytest.raises(CorruptFileError, match="JSON"):
        read_manifest(tmp_path)
    with pytest.raises(FileNotFoundError):
        read_manifest(tmp_path / "nope")


def _rgbd_dataset(tmp_path, rng, V=2, n=5, S=16):
    K = np.repeat(intrinsics_from_fovy(45, S, S)[None], V, 0)
    T = np.repeat(np.eye(4)[None], V, 0)
    T[:, 2, 3] = np.arange(V)
    files = {}
    d = tmp_path / "rgbd"
    for i in range(n):
        depth = rng.uniform(0.5, 1.5, size=(V, S, S)).astype(np.float32)
        depth[:, 0, 0] = np.nan
        depth[:, 0, 1] = 0.0
        depth[:, 0, 2] = -1.0
        files[f"{sample_id(i)}.npz"] = write_rgbd_sample(
            d / "samples" / f"{sample_id(i)}.npz",
            rgb=rng.integers(0, 256, size=(V, S, S, 3)).astype(np.uint8),
            depth=depth,
            labels=rng.integers(-1, 4, size=(V, S, S)),
            K=K,
            T_wc=T,
            near=0.4,
            far=1.4,
            source="test",
        )
    write_manifest(
        d,
        {
            "kind": "rgbd",
            "name": "t",
            "count": n,
            "splits": split_ids(n),
            "n_views": V,
            "samples": {"dir": "samples", "files": files},
        },
    )
    return d


def test_rgbd_sample_roundtrip_and_dataset_dict(tmp_path, rng):
    d = _rgbd_dataset(tmp_path, rng)
    s = read_rgbd_sample(d / "samples" / "000000.npz")
    assert s.rgb.shape == (2, 16, 16, 3) and s.depth.dtype == np.float32
    assert s.depth[0, 0, 0] == 0 and s.depth[0, 0, 2] == 0  # invalid depth stored as 0
    assert (s.near, s.far) == (0.4, 1.4)
    one = RGBDDataset(d, "train", views=1)[0]
    keys = {"x", "rgb", "depth", "valid", "labels", "K", "T_wc", "near", "far", "index"}
    assert set(one) == keys
    assert one["x"].shape == (4, 16, 16) and one["rgb"].shape == (3, 16, 16)
    assert one["depth"].shape == (1, 16, 16) and one["valid"].dtype == torch.bool
    assert one["labels"].shape == (16, 16) and one["labels"].dtype == torch.int64
    assert one["K"].shape == (3, 3) and one["T_wc"].shape == (4, 4) and one["T_wc"][2, 3] == 1.0
    assert not one["valid"][0, 0, :3].any() and (one["depth"][0, 0, :3] == 0).all()
    # x: RGB, then depth normalised by (d - near) / (far - near), clipped; invalid -> 1
    dn = ((torch.from_numpy(s.depth[1]) - 0.4) / 1.0).clamp(0, 1)
    assert torch.allclose(one["x"][3, 1:], dn[1:])
    assert (one["x"][3, 0, :3] == 1).all()
    assert torch.allclose(one["x"][:3], one["rgb"])
    multi = RGBDDataset(d, "train")[0]  # all stored views: leading V axis
    assert (
        multi["x"].shape == (2, 4, 16, 16)
        and multi["K"].shape == (2, 3, 3)
        and multi["labels"].shape == (2, 16, 16)
    )
    each = RGBDDataset(d, "train", views="each")
    assert len(each) == 2 * 3 and each[1]["x"].shape == (4, 16, 16)
    assert torch.equal(each[1]["rgb"], multi["rgb"][1])
    assert RGBDDataset(d, "train", views=[1])[0]["x"].shape == (1, 4, 16, 16)
    with pytest.raises(ValueError, match="views"):
        RGBDDataset(d, "train", views=5)


def test_rgbd_write_validates_shapes(tmp_path):
    with pytest.raises(ValueError, match="rgb"):
        write_rgbd_sample(
            tmp_path / "x.npz",
            rgb=np.zeros((1, 4, 4, 3), np.float32),
            depth=np.ones((1, 4, 4)),
            labels=np.zeros((1, 4, 4)),
            K=np.eye(3)[None],
            T_wc=np.eye(4)[None],
            near=0.1,
            far=1.0,
            source="t",
        )
    with pytest.raises(ValueError, match="near"):
        write_rgbd_sample(
            tmp_path / "x.npz",
            rgb=np.zeros((1, 4, 4, 3), np.uint8),
            depth=np.ones((1, 4, 4)),
            labels=np.zeros((1, 4, 4)),
            K=np.eye(3)[None],
            T_wc=np.eye(4)[None],
            near=1.0,
            far=1.0,
            source="t",
        )
