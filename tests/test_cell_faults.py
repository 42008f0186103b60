"""Start-up on a stopped arm: a protective stop is unlocked only on the operator's word, an e-stop never.

(Faults during a job are the runner's: tests/test_cell_runner.py walks every one on stub ports.)
"""

from __future__ import annotations

import pytest

from cell.job_setup import check_arm_ready
from drivers.errors import EmergencyStopError, ProtectiveStopError
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_clock import SimClock
from motion.poses import tool_down_pose


def _arm() -> SimArm:
    arm = SimArm(SimRig(), SimClock(), tool_down_pose([600.0, 0.0, 300.0]))
    arm.__enter__()
    return arm


def test_a_protective_stop_is_unlocked_only_when_the_operator_confirms() -> None:
    arm = _arm()
    arm.inject_protective_stop()
    with pytest.raises(ProtectiveStopError, match="--unlock-protective-stop"):
        check_arm_ready(arm, unlock_confirmed=False)
    assert arm.status().protective_stop
    check_arm_ready(arm, unlock_confirmed=True)
    assert not arm.status().protective_stop


def test_an_emergency_stop_is_never_cleared_by_software() -> None:
    arm = _arm()
    arm.inject_emergency_stop()
    with pytest.raises(EmergencyStopError, match="release it at the cell"):
        check_arm_ready(arm, unlock_confirmed=True)
    assert arm.status().emergency_stop
