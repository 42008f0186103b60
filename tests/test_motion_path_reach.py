"""The path check the cell makes before it sends a path: the straight line followed on one joint branch."""

from __future__ import annotations

import itertools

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


def test_a_full_turn_in_place_unwinds_a_wrist_that_a_path_would_drive_past_its_limit() -> None:
    from motion.tie_motion import TieMotionParams, yaw_of
    from motion.tie_planner import TiePathPlanner, TouchOff
    from motion.ur_kinematics import nominal_fk

    planner = TiePathPlanner(TieMotionParams(), 250.0, 1200.0)
    gun = np.eye(4)
    gun[2, 3] = 260.0
    wound = np.radians([189.5, -48.9, 86.0, -127.5, -91.3, 277.1])  # the last wrist joint 83° short of its limit
    start = nominal_fk(wound) @ gun
    turn = planner.turn_in_place(start, -2.0 * np.pi)
    assert len(turn) == 3 and np.allclose(turn[-1].T_base_tcp, start, atol=1e-9)
    steps = [start] + [w.T_base_tcp for w in turn]
    turns = [np.degrees((yaw_of(b) - yaw_of(a) + np.pi) % (2 * np.pi) - np.pi) for a, b in itertools.pairwise(steps)]
    assert all(abs(t) <= 120.5 for t in turns)  # the tool is tilted a little: its yaw turns about as much
    verdicts = []
    for bar_deg in range(0, 180, 10):
        approach, _ = planner.approach_for_touch(start, np.array([936.0, 424.0, -327.0]), np.radians(bar_deg),
                                                 TouchOff())
        direct = straight_moves_feasible(start, approach, gun, wound)
        unwound = straight_moves_feasible(start, [*turn, *approach], gun, wound)
        verdicts.append((direct, unwound))
    assert (False, True) in verdicts  # a yaw the wound wrist can't turn to, reached after the full turn
    assert all(unwound for _, unwound in verdicts)
