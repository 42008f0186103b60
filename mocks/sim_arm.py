"""A simulated arm: straight-line TCP moves on a trapezoidal profile, timed on a simulated clock.

It enforces what a real controller would: a reach limit (a target outside it triggers a protective stop
and the move is refused), and no motion while in a protective or emergency stop. It never sleeps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import invert, rotation_angle_deg
from drivers.errors import DeviceNotConnectedError, EmergencyStopError, ProtectiveStopError
from drivers.ports import ArmStatus, Tool
from mocks.rig import SimRig
from mocks.sim_clock import SimClock
from motion.move_cost import MoveProfile, move_time_s
from motion.waypoint import Waypoint

ANGULAR_SPEED_RAD_S = 1.0
ANGULAR_ACCEL_RAD_S2 = 2.0


@dataclass(frozen=True)
class ArmSample:
    """One logged arm pose: sim time (s) and T_base_flange (mm)."""

    time_s: float
    T_base_flange: NDArray[np.float64]


class SimArm:
    """Implements ``drivers.ports.ArmPort`` on a simulated clock."""

    def __init__(self, rig: SimRig, clock: SimClock, T_base_flange: NDArray[np.float64]) -> None:
        self._rig = rig
        self._clock = clock
        self._T_base_flange = np.array(T_base_flange, dtype=float)
        self._T_flange_tcp = np.eye(4)
        self._tool = Tool.FLANGE
        self._connected = False
        self._protective_stop = False
        self._emergency_stop = False
        self._teach_mode = False
        self.commands: list[tuple[str, NDArray[np.float64]]] = []
        self.trajectory: list[ArmSample] = []

    def __enter__(self) -> Self:
        self._connected = True
        return self

    def __exit__(self, *exc: object) -> None:
        self._connected = False

    # -- reading ---------------------------------------------------------------------------------
    def status(self) -> ArmStatus:
        self._require_connected()
        safety = "EMERGENCY_STOP" if self._emergency_stop else (
            "PROTECTIVE_STOP" if self._protective_stop else "NORMAL")
        return ArmStatus(mode="RUNNING", safety=safety, protective_stop=self._protective_stop,
                         emergency_stop=self._emergency_stop, steady=True, time_s=self._clock.now())

    def tcp_pose(self) -> NDArray[np.float64]:
        self._require_connected()
        return self._T_base_flange @ self._T_flange_tcp

    def flange_pose(self) -> NDArray[np.float64]:
        self._require_connected()
        return self._T_base_flange.copy()

    @property
    def tool(self) -> Tool:
        return self._tool

    # -- commanding ------------------------------------------------------------------------------
    def select_tool(self, tool: Tool, T_flange_tool: NDArray[np.float64]) -> None:
        self._require_connected()
        self._tool = tool
        self._T_flange_tcp = np.array(T_flange_tool, dtype=float)

    def move_linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        self.move_path([Waypoint(np.asarray(T_base_tcp, dtype=float), speed_mm_s, accel_mm_s2, 0.0)])

    def move_path(self, waypoints: Sequence[Waypoint]) -> None:
        """Run the path; blended corners are not stopped at, so a blended run is timed as one move."""
        self._require_motion_allowed()
        targets = [np.asarray(w.T_base_tcp, dtype=float) @ invert(self._T_flange_tcp) for w in waypoints]
        for w, target in zip(waypoints, targets, strict=True):
            self.commands.append(("move", w.T_base_tcp))
            if not self._rig.reach.contains(target):
                self._protective_stop = True
                raise ProtectiveStopError(
                    "arm", f"target flange position {np.round(target[:3, 3], 1).tolist()} mm is out of reach",
                    code="C153A0")
        run_length, run_angle, start = 0.0, 0.0, self._T_base_flange
        for w, target in zip(waypoints, targets, strict=True):
            run_length += float(np.linalg.norm(target[:3, 3] - start[:3, 3]))
            run_angle += np.radians(rotation_angle_deg(start[:3, :3], target[:3, :3]))
            start = target
            if w.blend_mm <= 0.0 or w is waypoints[-1]:
                duration = max(
                    float(move_time_s(run_length, MoveProfile(w.speed_mm_s, w.accel_mm_s2))),
                    float(move_time_s(run_angle, MoveProfile(ANGULAR_SPEED_RAD_S, ANGULAR_ACCEL_RAD_S2))),
                )
                self._clock.advance(duration)
                run_length, run_angle = 0.0, 0.0
            self._T_base_flange = target
            self.trajectory.append(ArmSample(self._clock.now(), target.copy()))

    def stop(self) -> None:
        self._require_connected()

    def set_teach_mode(self, enabled: bool) -> None:
        self._require_connected()
        self._teach_mode = enabled

    def unlock_protective_stop(self) -> None:
        self._require_connected()
        self._protective_stop = False

    def jog_to(self, T_base_flange: NDArray[np.float64], duration_s: float = 2.0) -> None:
        """Move the flange as a person would in teach mode (no speed profile; for the sim operator)."""
        if not self._teach_mode:
            raise ProtectiveStopError("arm", "hand-guiding is only possible in teach mode")
        self._clock.advance(duration_s)
        self._T_base_flange = np.array(T_base_flange, dtype=float)

    # -- fault injection for tests ---------------------------------------------------------------
    def inject_protective_stop(self) -> None:
        self._protective_stop = True

    def inject_emergency_stop(self, active: bool = True) -> None:
        self._emergency_stop = active

    # -- internals -------------------------------------------------------------------------------
    def _require_connected(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError("arm", "sim arm used before connecting")

    def _require_motion_allowed(self) -> None:
        self._require_connected()
        if self._emergency_stop:
            raise EmergencyStopError("arm", "emergency stop is active; release it to continue")
        if self._protective_stop:
            raise ProtectiveStopError("arm", "protective stop is active; the operator must unlock it")
        if self._teach_mode:
            raise ProtectiveStopError("arm", "arm is in teach mode; leave it before commanding motion")
