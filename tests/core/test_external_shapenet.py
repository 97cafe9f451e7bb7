"""Mesh scene builders: OBJ/MTL/STL readers, ShapeNetScenes on a fake ShapeNetCore v2 folder (real layout and
synset ids), and robosuite-objects from the meshes robosuite ships."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from dlp3d.core.data.external import meshes
from dlp3d.core.data.external import shapenet_scenes as sns
from dlp3d.core.data.format import read_manifest, read_voxel_sample, verify_dataset
from dlp3d.core.data.readers import VoxelDataset
from dlp3d.core.geometry import read_ply
from dlp3d.core.io import CorruptFileError

CUBE_V = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
CUBE_QUADS = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]


def _cube_obj(path, kd, mtl=True):
    lines = ["mtllib model_normalized.mtl"] if mtl else []
    lines += [f"v {x} {y} {z}" for x, y, z in CUBE_V] + ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
    lines += ["usemtl top"] if mtl else []
    lines += ["f " + " ".join(f"{i}/{k + 1}" for k, i in enumerate(q)) for q in CUBE_QUADS]  # quads, v/vt
    path.write_text("\n".join(lines) + "\n")
    if mtl:
        (path.parent / "model_normalized.mtl").write_text(
            f"newmtl top\nNs 10\nKa 1 1 1\nKd {kd[0]} {kd[1]} {kd[2]}\nd 1\n"
        )


def _cylinder_obj(path, kd, n=16, h=2.0):
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    # y-up like ShapeNet: the axis is y
    v = [(np.cos(t) * 0.3, y, np.sin(t) * 0.3) for y in (0, h) for t in th]
    lines = ["mtllib model_normalized.mtl"] + [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v]
    lines += ["usemtl side"]
    lines += [f"f {i + 1}//1 {(i + 1) % n + 1}//1 {(i + 1) % n + n + 1}//1 {i + n + 1}//1" for i in range(n)]
    lines += ["vn 0 1 0"]
    path.write_text("\n".join(lines) + "\n")
    (path.parent / "model_normalized.mtl").write_text(f"newmtl side\nKd {kd[0]} {kd[1]} {kd[2]}\n")


@pytest.fixture(scope="module")
def shapenet(tmp_path_factory):
    root = tmp_path_factory.mktemp("sn") / "ShapeNetCore.v2"
    colors = {}
    for k, synset in enumerate(sorted(sns.SHAPENET_CATEGORIES)):
        for j in range(2):
            d = root / synset / f"model{k}{j}" / "models"
            d.mkdir(parents=True)
            kd = np.round(np.random.default_rng(k * 2 + j).uniform(0.1, 0.9, 3), 3)
            colors[f"{sns.SHAPENET_CATEGORIES[synset]}/model{k}{j}"] = kd
            (_cube_obj if j == 0 else _cylinder_obj)(d / "model_normalized.obj", kd)
    return root, colors


def test_obj_reader_triangulates_and_reads_kd(tmp_path):
    p = tmp_path / "model_normalized.obj"
    _cube_obj(p, (0.2, 0.4, 0.6))
    m = meshes.read_obj(p)
    assert m.vertices.shape == (8, 3) and m.faces.shape == (12, 3) and m.uv.shape == (12, 3, 2)
    assert np.allclose(m.materials[0].kd, [0.2, 0.4, 0.6]) and (m.material == 0).all()
    pts, col = meshes.sample_surface(m, 6000, np.random.default_rng(0))
    assert np.allclose(np.abs(pts).max(1), 0.5)  # every point on the cube's surface
    per_face = np.bincount(
        np.argmax(np.abs(pts), 1) * 2 + (pts[np.arange(6000), np.argmax(np.abs(pts), 1)] > 0)
    )
    assert per_face.min() > 850  # area-uniform: ~1000 per face
    assert np.allclose(col, [0.2, 0.4, 0.6])
    _cube_obj(p, (0, 0, 0), mtl=False)
    assert np.allclose(meshes.sample_surface(meshes.read_obj(p), 10, np.random.default_rng(0))[1], 0.5)


def test_stl_binary_and_ascii(tmp_path):
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [0, 1, 0], [0, 0, 1]]], dtype=np.float32)
    data = b"\0" * 80 + struct.pack("<I", 2)
    for t in tri:
        data += struct.pack("<3f", 0, 0, 1) + t.tobytes() + b"\0\0"
    (tmp_path / "b.stl").write_bytes(data)
    text = (
        "solid x\n"
        + "".join(
            "facet normal 0 0 1\nouter loop\n"
            + "".join(f"vertex {a} {b} {c}\n" for a, b, c in t)
            + "endloop\n"
            "endfacet\n"
            for t in tri
        )
        + "endsolid x\n"
    )
    (tmp_path / "a.stl").write_text(text)
    for name in ("a.stl", "b.stl"):
        m = meshes.read_mesh(tmp_path / name)
        assert np.allclose(m.vertices[m.faces], tri)
    (tmp_path / "c.stl").write_bytes(data[:-7])
    with pytest.raises(CorruptFileError, match="STL"):
        meshes.read_stl(tmp_path / "c.stl")


def test_malformed_obj(tmp_path):
    p = tmp_path / "m.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    with pytest.raises(CorruptFileError, match="refers to vertex 7"):
        meshes.read_obj(p)
    p.write_text("v 0 0 nan?\nf 1 2 3\n")
    with pytest.raises(CorruptFileError, match="malformed vertex"):
        meshes.read_obj(p)
    p.write_text("v 0 0 0\n")
    with pytest.raises(CorruptFileError, match="no faces"):
        meshes.read_obj(p)


def test_shapenet_scenes_build(shapenet, tmp_path):
    root, colors = shapenet
    lib = sns.shapenet_library(root)
    assert len(lib.models) == 10 and lib.categories() == sorted(sns.SHAPENET_CATEGORIES.values())
    cfg = sns.MeshScenesConfig(count=4, resolutions=[16], points_min=500, points_max=800)
    out = sns.generate_mesh_scenes(tmp_path / "ds", lib, cfg, name="shapenet-scenes", progress=False)
    m = read_manifest(out)
    assert m["source"] == "ShapeNetCore v2" and verify_dataset(out) == 8
    for i in range(4):
        s = read_voxel_sample(out / "vox_16x16x16" / f"{i:06d}.npz")
        k = s.meta["n_objects"]
        assert 2 <= k <= 5 and s.meta["source"] == f"ply/{i:06d}.ply"
        c = read_ply(out / "ply" / f"{i:06d}.ply")
        for o in s.meta["objects"]:
            q = c.points[c.labels == o["label"]]
            cy, sy = np.cos(o["yaw"]), np.sin(o["yaw"])
            q = q @ np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])  # undo the yaw: the model's own axes
            ext = q.max(0) - q.min(0)
            assert abs(ext.max() - o["extent"]) < 0.015  # largest extent 8-22 cm (2 mm noise)
            assert 0.08 - 0.01 < ext.max() < 0.22 + 0.01 and q[:, 2].min() > -0.01
            # coloured from the material's Kd (uint8-rounded)
            kd = colors[f"{o['category']}/{o['model']}"]
            assert np.allclose(c.colors[c.labels == o["label"]], kd, atol=1 / 255 + 1e-6)
            if o["model"].endswith("1"):  # the y-up cylinder stands upright (z-up) after conversion
                assert ext[2] >= ext[:2].max() - 0.006
        boxes = [
            (c.points[c.labels == o["label"], :2].min(0), c.points[c.labels == o["label"], :2].max(0))
            for o in s.meta["objects"]
        ]
        assert len(boxes) == k
    # determinism: the same seed gives identical files
    out2 = sns.generate_mesh_scenes(tmp_path / "ds2", lib, cfg, name="shapenet-scenes", progress=False)
    assert (out / "ply" / "000002.ply").read_bytes() == (out2 / "ply" / "000002.ply").read_bytes()
    ds = VoxelDataset(out, "train", resolution=16)
    assert ds[0]["x"].shape == (3, 16, 16, 16) and ds[0]["occ"].sum() > 0


def test_shapenet_missing_category(tmp_path):
    from dlp3d.core.data.registry import DatasetUnavailableError

    (tmp_path / "ShapeNetCore.v2" / "03001627").mkdir(parents=True)
    with pytest.raises(DatasetUnavailableError, match="category"):
        sns.shapenet_library(tmp_path / "ShapeNetCore.v2")


def test_robosuite_objects_real_meshes(tmp_path):
    """Real-data smoke test: 2 scenes at 16^3 from the meshes robosuite ships (textured colours)."""
    lib = sns.robosuite_library()
    assert {"bottle", "can", "milk", "cereal"} <= set(lib.categories())
    cfg = sns.MeshScenesConfig(count=2, resolutions=[16], points_min=500, points_max=800)
    out = sns.generate_mesh_scenes(tmp_path / "ro", lib, cfg, name="robosuite-objects", progress=False)
    m = read_manifest(out)
    assert m["source"] == "robosuite object meshes" and "ShapeNet" not in str(m)
    c = read_ply(out / "ply" / "000000.ply")
    obj = c.colors[c.labels > 0]
    assert obj.std(0).max() > 0.05  # texture colours, not a flat grey
    s = VoxelDataset(out, "train", resolution=16)[0]
    assert s["x"].shape == (3, 16, 16, 16) and int(s["labels"].max()) >= 2
