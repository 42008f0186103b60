"""The gun interlock: the gun fires only when the arm is at the tie pose and still.

The runner asks this before every tie. It reads the arm, not the runner's belief of where the arm is,
so a move that ended early (a stop, a dropped command) can never lead to a tie in the wrong place.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import rotation_angle_deg
from drivers.ports import ArmPort


class InterlockError(RuntimeError):
    """The arm is not where the tie needs it, or not still; the gun was not fired."""


def check_ready_to_tie(arm: ArmPort, T_base_tie: NDArray[np.float64], tolerance_mm: float,
                       tolerance_deg: float = 1.0) -> None:
    """Raise InterlockError unless the TCP is within tolerance of ``T_base_tie`` and the arm is steady."""
    status = arm.status()
    if not status.ready_for_motion:
        raise InterlockError(f"arm is not ready (mode {status.mode}, safety {status.safety}); gun not fired")
    if not status.steady:
        raise InterlockError("arm is still moving; gun not fired")
    T_base_tcp = arm.tcp_pose()
    offset = float(np.linalg.norm(T_base_tcp[:3, 3] - T_base_tie[:3, 3]))
    if offset > tolerance_mm:
        raise InterlockError(f"TCP is {offset:.2f} mm from the tie pose (limit {tolerance_mm} mm); gun not fired")
    angle = rotation_angle_deg(T_base_tcp[:3, :3], T_base_tie[:3, :3])
    if angle > tolerance_deg:
        raise InterlockError(f"TCP is rotated {angle:.2f}° from the tie pose (limit {tolerance_deg}°); gun not fired")
