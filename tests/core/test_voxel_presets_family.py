"""Which column of the paper's hyperparameter table each dataset's `paper` preset reads."""

import pytest

from dlp3d.core.models.voxel.presets import _family


@pytest.mark.parametrize(
    "name, family",
    [
        ("generic-shapes-rgb", "generic-shapes"),
        ("generic-shapes-occ", "generic-shapes"),
        ("shapenet-scenes", "shapenet-scenes"),
        ("robosuite-objects", "shapenet-scenes"),
        ("rgbd-scenes-v2", "rgbd-sd-v2"),
        ("mimicgen", "mimicgen"),
    ],
)
def test_dataset_family(name, family):
    assert _family(name) == family
