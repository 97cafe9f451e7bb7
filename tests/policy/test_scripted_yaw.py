"""Scripted demonstrators' yaw planning (grasp branch, carry turn, final hand yaw); the NutAssembly episode
that needs the half-turn choice is in test_demos.py."""

import numpy as np
import pytest

from dlp3d.policy.demos.scripted import WRIST_YAW_RANGE, PickPlaceStep, ScriptedPolicy


def _planned(grasp_yaw, obj_yaw, period, rotations=None, yaw_home=0.0):
    """(grasp offset, planned object yaw, final hand offset) chosen by the planner; the step's callables are
    constants, so no simulator is needed."""
    R = np.array([[np.cos(obj_yaw), -np.sin(obj_yaw), 0], [np.sin(obj_yaw), np.cos(obj_yaw), 0], [0, 0, 1]])
    st = PickPlaceStep(
        obj=lambda e: (np.zeros(3), R),
        grasp=lambda e: np.zeros(3),
        grasp_yaw=lambda e: grasp_yaw,
        yaw_period=period,
        goal=lambda e: np.zeros(3),
        rotations=None if rotations is None else (lambda e: rotations),
    )
    pol = ScriptedPolicy([st])
    pol._yaw_home = yaw_home
    pol._plan_yaw(None, st)
    return pol._grasp_off, pol._phi, pol._final_off


def test_unturned_objects_take_the_smallest_wrist_turn():
    # cube (period pi/2): grasp yaw 1.0 from the start yaw -> the equivalent -0.571 (never a larger turn)
    o, phi, f = _planned(1.0, 1.0, np.pi / 2)
    assert phi is None and o == pytest.approx(1.0 - np.pi / 2) and f == pytest.approx(o)


def test_grasp_branch_stays_inside_the_wrist_range():
    # handle (period pi) at -1.5: outside the range (joint 7 would sit on its limit), so the other branch
    lo, hi = WRIST_YAW_RANGE
    o, _, _ = _planned(-1.5, 0.0, np.pi)
    assert lo <= o <= hi and o == pytest.approx(-1.5 + np.pi)


def test_carried_object_ends_with_the_hand_near_its_start_yaw_turning_the_long_way_if_needed():
    # nut at yaw 0.25 to be turned to pi; grasp offsets 0.2 or 0.2 + pi. The short turn (+2.89) from 0.2 ends
    # with the hand half turned (3.09: elbow onto its limit over the peg); the planner grasps at 0.2 + pi and
    # turns the long way (-3.39), ending at ~0
    o, phi, f = _planned(0.2, 0.25, np.pi, rotations=[(np.pi, 0.0)])
    assert phi == pytest.approx(np.pi)
    assert o == pytest.approx(0.2 + np.pi)
    assert f == pytest.approx(0.2 + np.pi + (np.pi - 0.25 - 2 * np.pi))
    assert abs(f) < 0.1
    # and the choice still respects the wrist range at the grasp and after the turn
    lo, hi = WRIST_YAW_RANGE
    assert lo <= o <= hi and lo <= f <= hi
