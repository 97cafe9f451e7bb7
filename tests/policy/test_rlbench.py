"""RLBench adapter: fails up front with what to install; pose conversions are exact."""

import numpy as np
import pytest

from dlp3d.policy.rlbench import (
    PERACT_TASKS,
    RLBenchEnv,
    RLBenchUnavailableError,
    quat_xyzw_to_rot6d,
    require_rlbench,
    rot6d_to_quat_xyzw,
)


def test_peract_subset():
    assert len(PERACT_TASKS) == 10 and PERACT_TASKS["close_jar"] == "CloseJar"


def test_fails_up_front_with_install_instructions():
    try:
        import rlbench  # noqa: F401

        pytest.skip("RLBench is installed here")
    except Exception:
        pass
    with pytest.raises(RLBenchUnavailableError, match="CoppeliaSim.*PyRep.*RLBench"):
        require_rlbench()
    with pytest.raises(RLBenchUnavailableError, match="COPPELIASIM_ROOT"):
        RLBenchEnv("close_jar")
    with pytest.raises(KeyError, match="PerAct subset"):
        RLBenchEnv("make_coffee")


def test_rot6d_quaternion_roundtrip():
    from scipy.spatial.transform import Rotation

    q = Rotation.random(20, random_state=0).as_quat()  # xyzw
    r6 = quat_xyzw_to_rot6d(q)
    R = Rotation.from_quat(q).as_matrix()
    assert np.allclose(r6[:, :3], R[:, :, 0]) and np.allclose(r6[:, 3:], R[:, :, 1])
    q2 = rot6d_to_quat_xyzw(r6 * 1.3 + 0.0)  # scale does not matter (Gram-Schmidt)
    assert np.allclose(np.abs((q * q2).sum(-1)), 1.0, atol=1e-9)
