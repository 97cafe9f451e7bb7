"""``PickPlaceCanTwoView``: robosuite's PickPlaceCan with a ``sideview`` camera added to its bins arena.

robosuite 1.5's bins arena has ``agentview`` but no ``sideview``; the paper fuses those two static cameras on
every MimicGen task. The added camera has the table arena's ``sideview`` orientation, aimed at the bins'
centre
(0.1, 0, 0.8) from 1.2 times the table sideview's distance so both bins are in view. Everything else (scene,
objects, success rule) is PickPlaceCan's.
"""

from __future__ import annotations

import numpy as np
from robosuite.environments.manipulation.pick_place import PickPlaceCan
from robosuite.utils.mjcf_utils import new_element

__all__ = ["PickPlaceCanTwoView", "SIDEVIEW_POSE"]

_TABLE_SIDEVIEW_POS = np.array([-0.05651774593317116, 1.2761224129427358, 1.4879572214102434])
_TABLE_SIDEVIEW_QUAT = (
    "0.009905065491771751 0.006877963156909582 0.5912228352893879 0.806418094001364"  # wxyz
)


def _sideview_pos() -> np.ndarray:
    gaze = np.array([0.0, 0.0, 0.8]) - _TABLE_SIDEVIEW_POS  # table sideview looks at the table centre
    return np.array([0.1, 0.0, 0.8]) - 1.2 * gaze


SIDEVIEW_POSE = (_sideview_pos(), _TABLE_SIDEVIEW_QUAT)


class PickPlaceCanTwoView(PickPlaceCan):
    """PickPlaceCan plus a ``sideview`` camera (see the module docstring)."""

    def _load_model(self):
        super()._load_model()
        pos, quat = SIDEVIEW_POSE
        cam = new_element(
            tag="camera", name="sideview", mode="fixed", pos=" ".join(f"{v:.6f}" for v in pos), quat=quat
        )
        self.model.worldbody.append(cam)
