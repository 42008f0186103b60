"""Nothing outside the safety envelope ever reaches the arm port."""

from __future__ import annotations

import numpy as np
import pytest

from cell.guarded_arm import GuardedArm
from drivers.ports import Tool
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_clock import SimClock
from motion.envelope import EnvelopeViolation, SafetyEnvelope
from motion.poses import tool_down_pose
from motion.waypoint import Waypoint

ENVELOPE = SafetyEnvelope((0.0, -800.0, -400.0), (1200.0, 800.0, 800.0), mat_top_z_mm=-332.0,
                          min_height_above_mat_mm=-10.0)


def _guarded() -> tuple[GuardedArm, SimArm]:
    arm = SimArm(SimRig(), SimClock(), tool_down_pose([700.0, 0.0, 300.0]))
    arm.__enter__()
    guarded = GuardedArm(arm, ENVELOPE, flange_points_mm=np.array([[0.0, -95.0, 62.0]]))
    guarded.select_tool(Tool.GUN, SimRig().T_flange_gun)
    return guarded, arm


@pytest.mark.parametrize(
    ("target", "limit"),
    [
        ([700.0, 0.0, -350.0], "minimum height"),
        ([1300.0, 0.0, 0.0], "x max"),
        ([700.0, -900.0, 0.0], "y min"),
    ],
)
def test_a_target_outside_is_refused_before_any_motion(target: list[float], limit: str) -> None:
    guarded, arm = _guarded()
    with pytest.raises(EnvelopeViolation, match=limit):
        guarded.move_linear(tool_down_pose(target), 100.0, 500.0)
    assert arm.commands == []


def test_a_path_with_one_bad_waypoint_sends_nothing() -> None:
    guarded, arm = _guarded()
    good = Waypoint(tool_down_pose([700.0, 100.0, 0.0]), 100.0, 500.0, 10.0)
    bad = Waypoint(tool_down_pose([700.0, 100.0, -360.0]), 100.0, 500.0, 0.0)
    with pytest.raises(EnvelopeViolation, match="waypoint 1"):
        guarded.move_path([good, bad])
    assert arm.commands == []


def test_the_flange_is_checked_too() -> None:
    guarded, arm = _guarded()
    # The TCP is inside, but the flange, 260 mm above it, would be above the box's top.
    with pytest.raises(EnvelopeViolation, match="tool point"):
        guarded.move_linear(tool_down_pose([700.0, 0.0, 700.0]), 100.0, 500.0)
    assert arm.commands == []
