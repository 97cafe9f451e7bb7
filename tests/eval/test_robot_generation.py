"""What the recon protocol hands the robot datasets' generator when it makes them on a fresh machine."""

import inspect

import pytest

from dlp3d.core.data.registry import get_dataset_spec
from dlp3d.eval.protocols.recon import GENERATE_DEFAULTS, _accepted
from dlp3d.eval.protocols.runner import import_plugins


@pytest.mark.parametrize("preset", sorted(GENERATE_DEFAULTS))
@pytest.mark.parametrize("name", ["mimicgen", "mimicgen-occ", "mimicgen-rgbd"])
def test_the_presets_image_size_does_not_change_the_robot_captures(name, preset):
    """The synthetic RGB-D image size (64 at cpu) is not the cameras' size: the robot frames are captured
    at the generator's own 128² (mimicgen-rgbd is loaded resized from them), as the committed rows were."""
    import_plugins(())
    gen = get_dataset_spec(name).generate
    got = _accepted(gen, {**GENERATE_DEFAULTS[preset], "progress": False})
    assert "image_size" not in got and "capture_size" not in got
    assert inspect.signature(gen).parameters["capture_size"].default == 128
    assert got["resolutions"] == [GENERATE_DEFAULTS[preset]["resolution"]]
