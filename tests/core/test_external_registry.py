"""The external datasets in the registry and the CLI: availability from the raw folders the README names,
conversion on first load, the ``dlp3d-eval data ...`` converters."""

from __future__ import annotations

import sys

import pytest

from dlp3d.core.data.registry import DatasetUnavailableError, get_dataset_spec, list_datasets, load_dataset


def test_registered_and_unavailable_with_instructions(tmp_path):
    names = set(list_datasets())
    assert {
        "rgbd-scenes-v2",
        "shapenet-scenes",
        "shapenet-scenes-occ",
        "robosuite-objects",
        "rlbench",
    } <= names
    for name, where in (
        ("rgbd-scenes-v2", "external/rgbd-scenes-v2/pc"),
        ("shapenet-scenes", "external/ShapeNetCore.v2"),
        ("rlbench", "external/rlbench/<task>"),
    ):
        spec = get_dataset_spec(name)
        assert spec.generate is None and not spec.is_available(tmp_path) and where in spec.instructions
        with pytest.raises(DatasetUnavailableError, match="external"):
            load_dataset(name, "train", root=tmp_path)
    ro = get_dataset_spec("robosuite-objects")
    assert ro.generate is not None and "ShapeNet" not in ro.summary.replace("not ShapeNet", "")


@pytest.mark.slow
def test_uw_converts_on_first_load(tmp_path):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from test_external_uw import _write_uw

    _write_uw(tmp_path / "external" / "rgbd-scenes-v2", n_scenes=1)
    spec = get_dataset_spec("rgbd-scenes-v2")
    assert spec.is_available(tmp_path)
    ds = load_dataset("rgbd-scenes-v2", "train", root=tmp_path, resolution=8)
    assert len(ds) == 5 and ds[0]["x"].shape == (3, 8, 8, 8)
    assert load_dataset("rgbd-scenes-v2", "train", root=tmp_path, resolution=4)[0]["occ"].shape == (
        1,
        4,
        4,
        4,
    )


def test_cli_robosuite_objects_and_rlbench(tmp_path, rlbench_modules_cli, capsys):
    from dlp3d.eval.cli import main

    assert (
        main(
            [
                "data",
                "robosuite-objects",
                "--root",
                str(tmp_path),
                "--count",
                "2",
                "--resolution",
                "8",
                "--no-progress",
            ]
        )
        == 0
    )
    assert "wrote" in capsys.readouterr().out
    ds = load_dataset("robosuite-objects", "train", root=tmp_path, resolution=8)
    assert len(ds) == 2 and ds[1]["x"].shape == (3, 8, 8, 8)
    src = tmp_path / "external" / "rlbench"
    rlbench_modules_cli(src)
    assert (
        main(
            [
                "data",
                "rlbench",
                "--root",
                str(tmp_path),
                "--task",
                "close_jar",
                "--resolution",
                "8",
                "--no-progress",
            ]
        )
        == 0
    )
    ds = load_dataset("rlbench", "train", root=tmp_path, resolution=8)  # the single task is picked
    assert len(ds) == 2 and ds[0]["x"].shape == (3, 8, 8, 8)
    assert len(load_dataset("rlbench", "train", root=tmp_path, task="close_jar", resolution=4)) == 2


@pytest.fixture
def rlbench_modules_cli(monkeypatch):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    import test_external_rlbench as t

    gen = t.rlbench_modules.__wrapped__(monkeypatch)

    def write(src):
        t._write_episode(src, *gen)

    return write
