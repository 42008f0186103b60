"""drivers.ur_checks: what a controller state means as an error, limits, reach, standstill."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from calibration.transforms import make_transform
from drivers.errors import ArmFault, EmergencyStopError, ProtectiveStopError, ReachError
from drivers.ur_checks import (
    ReachSphere,
    blocks_motion,
    check_motion_limits,
    check_reach,
    fit_blends,
    is_steady,
    segment_time,
    state_error,
)
from drivers.ur_codes import RobotMode, RuntimeState, SafetyMode
from motion.poses import tool_down_pose


@dataclass
class Snapshot:
    """The few RTDEReceiveInterface getters the checks read."""

    mode: int = RobotMode.RUNNING
    safety: int = SafetyMode.NORMAL
    runtime: int = RuntimeState.PLAYING

    def getRobotMode(self) -> int:
        return self.mode

    def getSafetyMode(self) -> int:
        return self.safety

    def getRuntimeState(self) -> int:
        return self.runtime

    def isProtectiveStopped(self) -> bool:
        return self.safety == SafetyMode.PROTECTIVE_STOP

    def isEmergencyStopped(self) -> bool:
        return self.safety in (SafetyMode.ROBOT_EMERGENCY_STOP, SafetyMode.SYSTEM_EMERGENCY_STOP)


@pytest.mark.parametrize(("state", "error", "text"), [
    (Snapshot(safety=SafetyMode.ROBOT_EMERGENCY_STOP, mode=RobotMode.POWER_OFF), EmergencyStopError, "e-stop"),
    (Snapshot(safety=SafetyMode.PROTECTIVE_STOP), ProtectiveStopError, "protective stop"),
    (Snapshot(safety=SafetyMode.SAFEGUARD_STOP), ArmFault, "SAFEGUARD_STOP"),
    (Snapshot(mode=RobotMode.IDLE), ArmFault, "IDLE, not RUNNING"),
    (Snapshot(runtime=RuntimeState.STOPPED), ArmFault, "script is not running"),
    (Snapshot(), ArmFault, "refused"),
])
def test_state_error_names_the_reason(state: Snapshot, error: type, text: str) -> None:
    exc = state_error(state, "move")
    assert type(exc) is error
    assert text in str(exc) and str(exc).startswith("arm: move:")


def test_only_running_with_normal_or_reduced_safety_allows_motion() -> None:
    assert not blocks_motion(Snapshot())
    assert not blocks_motion(Snapshot(safety=SafetyMode.REDUCED))  # a normal operating mode, lower limits
    assert blocks_motion(Snapshot(mode=RobotMode.IDLE))
    for stop in (SafetyMode.PROTECTIVE_STOP, SafetyMode.SAFEGUARD_STOP, SafetyMode.RECOVERY, SafetyMode.VIOLATION,
                 SafetyMode.FAULT, SafetyMode.SYSTEM_EMERGENCY_STOP):
        assert blocks_motion(Snapshot(safety=stop)), stop.name


def test_motion_limits() -> None:
    check_motion_limits(250.0, 1200.0, 10.0)
    for speed, accel, blend in [(0.0, 1.0, 0.0), (3001.0, 1.0, 0.0), (1.0, -1.0, 0.0), (1.0, 1.0, -0.1)]:
        with pytest.raises(ValueError):
            check_motion_limits(speed, accel, blend)


def test_reach_is_checked_on_the_flange_not_the_tool_tip() -> None:
    reach = ReachSphere((0.0, 0.0, 181.0), 1300.0)
    gun = make_transform(np.eye(3), [0.0, 0.0, 260.0])
    tip = tool_down_pose([1250.0, 0.0, -79.0])  # flange 260 mm above: (1250, 0, 181), inside
    check_reach(reach, [tip], gun)
    with pytest.raises(ReachError, match="1350 mm from the shoulder"):
        check_reach(reach, [tool_down_pose([1350.0, 0.0, -79.0])], gun)


def test_standstill_and_segment_time() -> None:
    assert is_steady([0.0, 5e-5, 0.0, 0.0, 0.0, 5e-4])
    assert not is_steady([0.001, 0.0, 0.0, 0.0, 0.0, 0.0])
    a, b = tool_down_pose([0.0, 0.0, 0.0]), tool_down_pose([100.0, 0.0, 0.0])
    assert segment_time(a, b, 50.0, 100.0) == pytest.approx(2.0 + 1.0)


def test_blends_over_half_a_segment_are_trimmed_within_the_slack_and_refused_beyond() -> None:
    start, a, b = (tool_down_pose(p) for p in ([0.0, 0.0, 0.0], [40.0, 0.0, 0.0], [40.0, 10.0, 0.0]))
    assert fit_blends(start, [a, b], [4.0, 0.0], slack_mm=0.1) == [4.0, 0.0]
    # planned as exactly half (5 mm) from a pose the arm reports 0.04 mm nearer the first waypoint
    near = tool_down_pose([0.04, 0.0, 0.0])
    trimmed = fit_blends(near, [a, b], [5.0, 0.0], slack_mm=0.1)[0]
    assert trimmed == pytest.approx(5.0 - 0.002)  # 10 mm after it: that side limits; rounding margin kept
    assert fit_blends(near, [tool_down_pose([10.0, 0.0, 0.0]), b], [5.0, 0.0], slack_mm=0.1)[0] == \
        pytest.approx(0.5 * 9.96 - 0.002)
    with pytest.raises(ValueError, match="waypoint 0 exceeds half"):
        fit_blends(start, [a, b], [6.0, 0.0], slack_mm=0.1)
    assert fit_blends(start, [a, b], [0.0, 99.0], slack_mm=0.1) == [0.0, 99.0]  # the last one ends at rest
