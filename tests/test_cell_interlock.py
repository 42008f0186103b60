"""The gun interlock: no tie unless the arm is at the tie pose, still, and in a normal state."""

from __future__ import annotations

import numpy as np
import pytest

from cell.interlock import InterlockError, check_ready_to_tie
from drivers.ports import ArmStatus
from motion.poses import tool_down_pose


class _Arm:
    def __init__(self, pose: np.ndarray, steady: bool = True, safety: str = "NORMAL") -> None:
        self.pose, self.steady, self.safety = pose, steady, safety

    def status(self) -> ArmStatus:
        return ArmStatus("RUNNING", self.safety, self.safety == "PROTECTIVE_STOP", False, self.steady, 0.0)

    def tcp_pose(self) -> np.ndarray:
        return self.pose


TIE = tool_down_pose([600.0, 100.0, -332.0], 0.3)


def test_at_pose_and_still_passes() -> None:
    nudged = TIE.copy()
    nudged[0, 3] += 0.3
    check_ready_to_tie(_Arm(nudged), TIE, tolerance_mm=0.5)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("arm", "message"),
    [
        (_Arm(tool_down_pose([600.0, 100.0, -331.0], 0.3)), "1.00 mm from the tie pose"),
        (_Arm(tool_down_pose([600.0, 100.0, -332.0], 0.4)), "rotated"),
        (_Arm(TIE, steady=False), "still moving"),
        (_Arm(TIE, safety="PROTECTIVE_STOP"), "not ready"),
    ],
)
def test_anything_else_refuses_to_fire(arm: _Arm, message: str) -> None:
    with pytest.raises(InterlockError, match=message):
        check_ready_to_tie(arm, TIE, tolerance_mm=0.5)  # type: ignore[arg-type]
