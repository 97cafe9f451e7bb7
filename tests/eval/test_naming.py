"""The paper's dataset names come from the datasets' registrations (``paper:<Name>`` tags), never from
matching our dataset names."""

import json

import pytest

from dlp3d.core.data import registry
from dlp3d.core.data.registry import get_dataset_spec
from dlp3d.eval.protocols.naming import paper_dataset

PAPER_DATASET = {
    "2d-generic-shapes": "2DGenericShapes",
    "generic-shapes-occ": "GenericShapes",
    "generic-shapes-rgb": "GenericShapes",
    "generic-shapes-rgbd": "BlenderShapes",
    "mimicgen": "MimicGen",
    "mimicgen-occ": "MimicGen",
    "mimicgen-rgbd": "MimicGen",
    "rgbd-scenes-v2": "RGB-D-SD-v2",
    "rlbench": "RLBench",
    "robosuite-objects": "robosuite-objects (not in the paper)",
    "shapenet-scenes": "ShapeNetScenes",
    "shapenet-scenes-occ": "ShapeNetScenes",
}


def _paper(name: str) -> str:
    return paper_dataset(name, tuple(get_dataset_spec(name).tags))


def test_every_registered_dataset_has_the_paper_name_it_had():
    """(tests/core/test_dataset_families.py pins which datasets are registered)"""
    assert {d: _paper(d) for d in PAPER_DATASET} == PAPER_DATASET


def test_an_imported_dataset_keeps_its_own_name(tmp_path, monkeypatch):
    """Named like a paper dataset, it is still not the paper's: it is not put next to the paper's rows."""
    monkeypatch.setenv("DLP3D_DATA", str(tmp_path))
    monkeypatch.setattr(registry, "_IMPORTED", {})
    for name in ("generic-shapes-kitchen", "mimicgen-mine"):
        (tmp_path / name).mkdir()
        manifest = {"name": name, "kind": "voxels", "imported": {"from": "ply", "channels": "rgb"}}
        (tmp_path / name / "manifest.json").write_text(json.dumps(manifest))
        assert _paper(name) == name


def test_one_modality_name_per_dataset_kind_and_its_table():
    from dlp3d.core.data.modality import MODALITIES, in_channels, modality_of, spatial_dims
    from dlp3d.eval.protocols.naming import DEFAULT_METHODS, RECON_TABLE, recon_table

    assert modality_of({"kind": "voxels", "channels": 3}) == "rgb_voxels"
    assert modality_of({"kind": "voxels", "channels": 1}) == "occ_voxels"
    assert modality_of({"kind": "rgbd", "channels": 4}) == "rgbd"
    assert set(DEFAULT_METHODS) == set(RECON_TABLE) == set(MODALITIES)
    assert [in_channels(m) for m in MODALITIES] == [3, 1, 4] and spatial_dims("rgbd") == 2
    assert recon_table("voxels", 1, "3d-dlp-v") == "recon_occupancy_voxels"
    assert recon_table("rgbd", 4, "savi") == "slot_comparison_rgbd"
    with pytest.raises(ValueError, match="no modality"):
        modality_of({"kind": "rgbd", "channels": 3})
