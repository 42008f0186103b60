"""The path check the cell makes before it sends a path: the straight line followed on one joint branch."""

from __future__ import annotations

import numpy as np

from motion.path_reach import straight_moves_feasible
from motion.poses import tool_down_pose
from motion.ur_kinematics import CELL_REFERENCE_JOINTS_RAD, nominal_ik, nominal_ik_closest
from motion.waypoint import Waypoint

FLANGE = np.eye(4)  # the check on the flange itself


def _move(xyz: list[float], yaw: float = 0.0) -> list[Waypoint]:
    return [Waypoint(tool_down_pose(xyz, yaw), 250.0, 1200.0)]


def test_a_short_move_in_front_of_the_base_is_feasible_and_one_out_of_reach_is_not() -> None:
    start = tool_down_pose([700.0, 0.0, 0.0], 0.0)
    assert straight_moves_feasible(start, _move([750.0, 100.0, 0.0]), FLANGE)
    assert not straight_moves_feasible(start, _move([1600.0, 0.0, 0.0]), FLANGE)  # a UR10e reaches 1300 mm


def test_the_check_follows_the_branch_the_arm_reports() -> None:
    start = tool_down_pose([700.0, 0.0, 0.0], 0.0)
    reference = nominal_ik_closest(start, CELL_REFERENCE_JOINTS_RAD)
    assert reference is not None
    path = _move([700.0, 200.0, 0.0], 0.5)
    # Reported joints on the reference branch: the same verdict as the check made from the reference.
    assert straight_moves_feasible(start, path, FLANGE, reference) == straight_moves_feasible(start, path, FLANGE)
    # On each other branch the line is followed from there: some verdicts differ, so the branch is used.
    verdicts = {straight_moves_feasible(start, _move([727.0, 826.0, 246.0], 1.38), FLANGE, q)
                for q in nominal_ik(start)}
    assert verdicts == {True, False}
