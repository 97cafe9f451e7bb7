"""Your own scenes: a folder of PLY clouds (random boxes and spheres, not GenericShapes) and a folder of RGB-D
frames are imported with `dlp3d-eval data ply | rgbd`, then trained, evaluated, viewed and edited by name
through the CLI; every kind of bad input stops the import with a message naming the file."""

import json

import numpy as np
import pytest
from own_scenes_fixture import BOX, blocks_scene, write_blocks_folder, write_frames_folder

from dlp3d.core.data.format import read_manifest, verify_dataset
from dlp3d.core.data.registry import get_dataset_spec, list_datasets, load_dataset
from dlp3d.core.geometry import PointCloud, read_ply, write_ply
from dlp3d.eval.cli import main

BOX_ARGS = [str(v) for v in BOX]


def _ply(tmp_path, src, name="mine", *extra):
    return main(
        ["data", "ply", "--src", str(src), "--name", name, "--box", *BOX_ARGS, "--resolution", "16"]
        + ["--root", str(tmp_path / "data"), "--no-progress", *extra]
    )


@pytest.mark.slow
def test_ply_folder_trains_views_edits_and_evaluates_by_name(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DLP3D_DATA", str(tmp_path / "data"))
    src = write_blocks_folder(tmp_path / "scans", n=6, nan_in_first=7)
    assert _ply(tmp_path, src, "my-blocks") == 0
    out = capsys.readouterr().out
    assert "scan_00.ply: dropped 7 NaN/inf points, 5 points outside the box" in out
    d = tmp_path / "data" / "my-blocks"
    m = read_manifest(d)
    assert m["count"] == 6 and m["counts"] == {"train": 4, "val": 1, "test": 1}
    assert verify_dataset(d) == 12  # 6 PLY + 6 grids, every checksum right
    scenes = m["imported"]["scenes"]
    assert scenes[0]["n_nonfinite"] == 7 and scenes[0]["n_outside"] == 5
    assert [s["labels"] for s in scenes] == ["property label"] * 3 + [
        f"sidecar scan_{i:02d}.label" for i in (3, 4, 5)
    ]
    # the stored cloud is the input's finite points inside the box, labels kept (property or sidecar)
    kept = read_ply(d / "ply" / "000004.ply")
    assert len(kept) == scenes[4]["n_kept"] and set(np.unique(kept.labels)) == set(range(0, 2 + 4 % 3 + 1))
    # registered by name, from the manifest alone
    assert "my-blocks" in list_datasets(imported=True) and "my-blocks" not in list_datasets()
    spec = get_dataset_spec("my-blocks")
    assert (spec.kind, spec.channels) == ("voxels", 3)
    ds = load_dataset("my-blocks", "train", resolution=16)
    assert ds[0]["x"].shape == (3, 16, 16, 16) and int(ds[0]["labels"].max()) >= 1
    assert load_dataset("my-blocks", "test", resolution=8)[0]["x"].shape == (
        3,
        8,
        8,
        8,
    )  # added from the PLYs
    # re-running the same import reuses the dataset
    assert _ply(tmp_path, src, "my-blocks") == 0

    run = tmp_path / "run"
    args = ["train", "--model", "3d-dlp-vc", "--dataset", "my-blocks", "--preset", "smoke", "--out", str(run)]
    assert main([*args, "--no-progress"]) == 0
    assert "checkpoint:" in capsys.readouterr().out
    assert main(["view", "--checkpoint", str(run), "--out", str(tmp_path / "v.rrd")]) == 0
    assert (tmp_path / "v.rrd").stat().st_size > 0 and (tmp_path / "v_decomposition.png").exists()
    edit = tmp_path / "edit"
    assert (
        main(
            [
                "edit",
                "--checkpoint",
                str(run),
                "--particle",
                "0",
                "--move",
                "0.1",
                "0",
                "0",
                "--out",
                str(edit),
            ]
        )
        == 0
    )
    assert json.loads((edit / "edit.json").read_text())["dataset"] == "my-blocks"
    # recon at the smoke preset keeps its data under <out>/data, and still finds the imported dataset
    rec = tmp_path / "recon"
    cmd = [
        "recon",
        "--dataset",
        "my-blocks",
        "--methods",
        "3d-dlp-vc",
        "--preset",
        "smoke",
        "--out",
        str(rec),
    ]
    assert main([*cmd, "--no-progress"]) == 0
    results = list((rec / "results").rglob("*.json"))
    assert results and json.loads(results[0].read_text())["dataset"] == "my-blocks"


@pytest.mark.slow
def test_rgbd_frames_import_as_rgbd_and_as_voxels(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DLP3D_DATA", str(tmp_path / "data"))
    src = write_frames_folder(tmp_path / "frames", n=4, size=(40, 48))
    root = ["--root", str(tmp_path / "data"), "--no-progress"]
    assert main(["data", "rgbd", "--src", str(src), "--name", "my-frames", *root]) == 0
    assert "f000.json: 3 pixels without valid depth (0, NaN or inf)" in capsys.readouterr().out
    m = read_manifest(tmp_path / "data" / "my-frames")
    assert (m["kind"], m["n_views"], m["image_size"], m["count"]) == ("rgbd", 1, [40, 48], 4)
    s = load_dataset("my-frames", "train")[0]
    assert s["x"].shape == (4, 40, 48) and int((s["labels"] == -1).sum()) == 3 and int(s["labels"].max()) == 1
    assert float(s["depth"].max()) == pytest.approx(1.0) and float(
        s["depth"][0][s["labels"] == 1].mean()
    ) == pytest.approx(0.8)
    r = load_dataset("my-frames", "train", image_size=32)[0]  # the preset's size, as train/recon ask for it
    assert r["x"].shape == (4, 32, 32) and r["K"][0, 0] == pytest.approx(40.0 * 32 / 48)
    run = tmp_path / "run-d"
    assert (
        main(
            [
                "train",
                "--model",
                "3d-dlp-d",
                "--dataset",
                "my-frames",
                "--preset",
                "smoke",
                "--out",
                str(run),
                "--no-progress",
            ]
        )
        == 0
    )
    assert main(["view", "--checkpoint", str(run), "--out", str(tmp_path / "d.rrd"), "--no-png"]) == 0
    # with a box the frames are back-projected, fused and voxelised instead
    box = ["--box", "-1", "-1", "0.5", "1", "1", "1.2", "--resolution", "16"]
    assert main(["data", "rgbd", "--src", str(src), "--name", "my-frames-vox", *box, *root]) == 0
    v = load_dataset("my-frames-vox", "train", resolution=16)[0]
    assert v["x"].shape == (3, 16, 16, 16) and set(v["labels"].unique().tolist()) == {-1, 0, 1}


# ----------------------------------------------------------------------------------------------- bad input
def _cloud(rng=None):
    return blocks_scene(rng or np.random.default_rng(1), 2)


def _err(capsys) -> str:
    return capsys.readouterr().err.strip()


def test_bad_ply_inputs_name_the_file(tmp_path, capsys):
    said = {}
    # no points inside the box
    far = tmp_path / "far"
    far.mkdir()
    c = _cloud()
    write_ply(far / "a.ply", PointCloud(c.points + [10.0, 0, 0], c.colors, c.labels))
    assert _ply(tmp_path, far) == 1
    said["no points inside the box"] = e = _err(capsys)
    assert f"{far / 'a.ply'}: no points inside the box" in e and "check --box" in e
    # no colours for an RGB dataset
    gray = tmp_path / "gray"
    gray.mkdir()
    write_ply(gray / "a.ply", PointCloud(c.points, None, c.labels))
    assert _ply(tmp_path, gray) == 1
    said["no colours"] = e = _err(capsys)
    assert f"{gray / 'a.ply'}: has no red/green/blue colours" in e and "--channels occ" in e
    assert _ply(tmp_path, gray, "mine-occ", "--channels", "occ") == 0  # occupancy only: fine
    capsys.readouterr()
    # mismatched label count (sidecar)
    mis = tmp_path / "mis"
    mis.mkdir()
    write_ply(mis / "a.ply", PointCloud(c.points, c.colors))
    (mis / "a.label").write_text("\n".join("1" for _ in range(len(c) - 3)))
    assert _ply(tmp_path, mis) == 1
    said["mismatched label count"] = e = _err(capsys)
    assert f"{mis / 'a.label'}: {len(c) - 3} labels for {len(c)} points" in e
    # unreadable file
    bad = tmp_path / "bad"
    bad.mkdir()
    write_ply(bad / "a.ply", c)
    (bad / "b.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\n"
    )
    assert _ply(tmp_path, bad) == 1
    said["unreadable file"] = e = _err(capsys)
    assert f"{bad / 'b.ply'}: not a readable PLY point cloud" in e
    assert not (tmp_path / "data" / "mine").exists()  # a failed first import leaves nothing behind
    # NaN coordinates: dropped and counted, not an error
    nan = tmp_path / "nan"
    write_blocks_folder(nan, n=3, nan_in_first=4)
    assert _ply(tmp_path, nan) == 0
    said["NaN coordinates"] = o = capsys.readouterr().out.splitlines()[0]
    assert o == "scan_00.ply: dropped 4 NaN/inf points, 5 points outside the box"
    # a name that is a built-in dataset
    assert _ply(tmp_path, nan, "generic-shapes-rgb") == 1
    said["built-in name"] = e = _err(capsys)
    assert "'generic-shapes-rgb' is a built-in dataset" in e
    (tmp_path / "said.json").write_text(json.dumps(said, indent=1))
    print(json.dumps(said, indent=1))


def test_bad_rgbd_inputs_name_the_file(tmp_path, capsys):
    from PIL import Image

    def run(src):
        return main(
            [
                "data",
                "rgbd",
                "--src",
                str(src),
                "--name",
                "f",
                "--root",
                str(tmp_path / "data"),
                "--no-progress",
            ]
        )

    said = {}
    base = write_frames_folder(tmp_path / "ok", n=1)
    frame = json.loads((base / "f000.json").read_text())

    def folder(name, **changes):
        d = tmp_path / name
        write_frames_folder(d, n=1)
        (d / "f000.json").write_text(json.dumps({**frame, **changes}))
        return d

    d = folder("gray")
    Image.fromarray(np.zeros((40, 48), np.uint8)).save(d / "f000.png")
    assert run(d) == 1
    said["no colours"] = e = _err(capsys)
    assert e.startswith(f"dlp3d-eval data rgbd: {d / 'f000.png'}: has no colours (image mode 'L')")
    d = folder("lab")
    Image.fromarray(np.zeros((20, 48), np.uint8)).save(d / "f000_labels.png")
    assert run(d) == 1
    said["mismatched label count"] = e = _err(capsys)
    assert f"{d / 'f000_labels.png'}: labels are [20, 48] but the frame is [40, 48]" in e
    d = folder("broken")
    (d / "f000_depth.png").write_bytes(b"\x89PNG broken")
    assert run(d) == 1
    said["unreadable file"] = e = _err(capsys)
    assert f"{d / 'f000_depth.png'}: not a readable image" in e
    d = folder("nokey", K=None)
    bad = json.loads((d / "f000.json").read_text())
    del bad["K"]
    (d / "f000.json").write_text(json.dumps(bad))
    assert run(d) == 1
    said["missing camera"] = e = _err(capsys)
    assert f"{d / 'f000.json'}: lacks the keys ['K']" in e
    d = folder("pose", T_wc=(2 * np.eye(4)).tolist())
    assert run(d) == 1
    said["bad pose"] = e = _err(capsys)
    assert f"{d / 'f000.json'}: bad camera: T_wc: expected a rigid transform" in e
    d = folder("outside")
    assert (
        main(
            [
                "data",
                "rgbd",
                "--src",
                str(d),
                "--name",
                "f",
                "--box",
                "5",
                "5",
                "5",
                "6",
                "6",
                "6",
                "--root",
                str(tmp_path / "data"),
            ]
        )
        == 1
    )
    said["no points inside the box"] = e = _err(capsys)
    assert f"{d / 'f000.json'}: no points inside the box" in e
    print(json.dumps(said, indent=1))


@pytest.mark.slow
def test_recon_with_nothing_to_run_exits_nonzero_listing_the_names(tmp_path, monkeypatch, capsys):
    """An unknown dataset name (or one whose files are missing) is no longer a silent success; an imported
    dataset under --data-root is known by name."""
    monkeypatch.setenv("DLP3D_DATA", str(tmp_path / "default-root"))
    out = ["--preset", "smoke", "--out", str(tmp_path / "r"), "--no-progress"]
    assert main(["recon", "--dataset", "no-such-dataset", *out]) == 2
    err = capsys.readouterr().err
    assert "dlp3d-eval recon: nothing to run: every dataset asked for was skipped:" in err
    assert "dataset no-such-dataset: unknown dataset 'no-such-dataset'" in err
    assert "known datasets: 2d-generic-shapes, generic-shapes-occ, generic-shapes-rgb" in err
    assert main(["recon", "--dataset", "no-such-dataset", *out, "--dry-run"]) == 2
    capsys.readouterr()
    src = write_blocks_folder(tmp_path / "scans", n=4)
    assert _ply(tmp_path, src, "elsewhere") == 0  # under tmp_path/data, not the default root
    capsys.readouterr()
    assert main(["recon", "--dataset", "nope", "--data-root", str(tmp_path / "data"), *out]) == 2
    assert "imported datasets (data root): elsewhere" in capsys.readouterr().err
    plan = [
        "recon",
        "--dataset",
        "elsewhere",
        "--methods",
        "3d-dlp-vc",
        "--data-root",
        str(tmp_path / "data"),
    ]
    assert main([*plan, *out, "--dry-run"]) == 0
    assert "job  recon elsewhere/3d-dlp-vc/seed0" in capsys.readouterr().out
    assert main(["recon", "--dataset", "generic-shapes-rgb", "--methods", "no-such-model", *out]) == 2
    err = capsys.readouterr().err
    assert "every method asked for was skipped" in err and "known methods: " in err and "3d-dlp-vc" in err
