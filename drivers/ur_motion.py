"""Motion supervision: start a move, watch it on the state stream, and return only once it arrived.

Why moves are asynchronous: ur_rtde's blocking ``moveL`` holds the Python GIL for the whole move and
only notices a dead link after its 300 s execution timeout. So every move starts with
``asynchronous=True`` and is watched from Python with the driver's own deadlines: a protective stop or
e-stop raises at once, a stalled stream stops the arm and raises, a move that ends short of its
target raises, and a move that overruns twice its estimated time plus 10 s is stopped and raises.

A path move has one more wait: ur_rtde's ``moveL(path)`` stops the control script, re-uploads it
with the path injected, and then waits for it to run with no deadline at all. A controller that
refuses the script (it does not compile, the arm is in Local control) would hang the driver, so that
call gets ``path_start_timeout_s``; past it the wedged control interface is killed and the program
stopped from the dashboard, so the arm cannot start the path late.

"Arrived" means steady (``ur_checks.is_steady``) and within ``position_tolerance_mm`` and
``angle_tolerance_deg`` of the target: a real arm settles a few hundredths of a millimetre from
where it was sent (its repeatability), never exactly on it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import rotation_angle_deg
from drivers.errors import ArmFault, DeviceNotConnectedError, DeviceTimeoutError
from drivers.ur_checks import (
    blocks_motion,
    check_motion_limits,
    check_reach,
    fit_blends,
    is_steady,
    segment_time,
)
from drivers.ur_codes import RuntimeState
from drivers.ur_link import URLink
from drivers.ur_readiness import Readiness
from drivers.ur_stream import POLL_S, StateStream
from drivers.ur_units import mm_to_m, pose_from_ur, pose_to_ur
from motion.reach import ReachSphere
from motion.waypoint import Waypoint

log = logging.getLogger(__name__)

DEVICE = "arm"


class ConnectionLost(Exception):
    """Internal: the link dropped and was rebuilt while a motion was being watched."""


class MotionSupervisor:
    """Runs and watches moves. Tolerances in mm and degrees, times in seconds, deceleration in mm/s².

    ``T_flange_tcp`` returns the TCP offset in force (None while unknown), for the reach check.
    """

    def __init__(
        self,
        link: URLink,
        stream: StateStream,
        readiness: Readiness,
        *,
        T_flange_tcp: Callable[[], NDArray[np.float64] | None],
        reach: ReachSphere | None,
        position_tolerance_mm: float,
        angle_tolerance_deg: float,
        settle_timeout_s: float,
        stop_decel_mm_s2: float,
        path_start_timeout_s: float,
    ) -> None:
        self._link = link
        self._stream = stream
        self._readiness = readiness
        self._T_flange_tcp = T_flange_tcp
        self.reach = reach
        self._pos_tol_mm = position_tolerance_mm
        self._ang_tol_deg = angle_tolerance_deg
        self._settle_timeout_s = settle_timeout_s
        self._stop_decel_mm_s2 = stop_decel_mm_s2
        self.path_start_timeout_s = path_start_timeout_s
        self.teach = False

    # ----- the moves ------------------------------------------------------------------------------------
    def linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        """A straight-line move; resumed once after a dropped link (it stays on its line)."""
        check_motion_limits(speed_mm_s, accel_mm_s2, 0.0)
        target = pose_to_ur(T_base_tcp)
        self.check_targets([T_base_tcp])
        estimate = segment_time(self._tcp_pose(), T_base_tcp, speed_mm_s, accel_mm_s2)

        def start() -> bool:
            return bool(self._link.ctl("moveL", target, mm_to_m(speed_mm_s), mm_to_m(accel_mm_s2), True))

        try:
            self.run("move_linear", start, T_base_tcp, estimate)
        except ConnectionLost:
            # The arm stopped somewhere on the straight line to the target; resuming it stays on that line.
            log.warning("link to %s dropped during a linear move; resuming it once", self._link.host)
            try:
                self.run("move_linear", start, T_base_tcp, estimate)
            except ConnectionLost as exc:
                raise DeviceNotConnectedError(DEVICE, "the link dropped twice during one linear move") from exc

    def path(self, waypoints: Sequence[Waypoint]) -> None:
        """A blended path with ur_rtde's ``moveL(path)``; not resumed after a dropped link (it would retrace)."""
        if not waypoints:
            raise ValueError("a path needs at least one waypoint")
        for wp in waypoints:
            check_motion_limits(wp.speed_mm_s, wp.accel_mm_s2, wp.blend_mm)
        self.check_targets([wp.T_base_tcp for wp in waypoints])
        receive = self._stream.sample()
        previous = pose_from_ur(receive.getActualTCPPose())
        # The controller measures the first segment from its set-point, not from where the arm reports it is.
        setpoint = pose_from_ur(receive.getTargetTCPPose())
        blends = fit_blends(setpoint, [wp.T_base_tcp for wp in waypoints], [wp.blend_mm for wp in waypoints],
                            slack_mm=self._pos_tol_mm)
        blends[-1] = 0.0  # the path ends at rest on its last waypoint
        rows = [[*pose_to_ur(wp.T_base_tcp), mm_to_m(wp.speed_mm_s), mm_to_m(wp.accel_mm_s2), mm_to_m(blend)]
                for wp, blend in zip(waypoints, blends, strict=True)]
        estimate = 0.0
        for wp in waypoints:
            estimate += segment_time(previous, wp.T_base_tcp, wp.speed_mm_s, wp.accel_mm_s2)
            previous = wp.T_base_tcp
        try:
            self.run("move_path", lambda: self._start_path(rows), waypoints[-1].T_base_tcp, estimate)
        except ConnectionLost as exc:
            raise ArmFault(DEVICE, "the link dropped during a path move and was restored; the arm stopped "
                                   "part-way and the path was not resumed") from exc

    def _start_path(self, rows: list[list[float]]) -> bool:
        """``moveL(path, async)`` with a deadline on its script re-upload (see the module docstring).

        Raises:
            DeviceTimeoutError: the re-uploaded script was not running within ``path_start_timeout_s``.
        """
        timeout_s = self.path_start_timeout_s
        try:
            return bool(self._link.ctl("moveL", rows, True, timeout_s=timeout_s))
        except DeviceTimeoutError as exc:
            try:  # the control process is gone; the dashboard still reaches the controller
                self._link.dashboard.call("stop")
            except DeviceNotConnectedError as stop_exc:
                log.warning("could not stop the program of %s from the dashboard: %s", self._link.host, stop_exc)
            raise DeviceTimeoutError(
                DEVICE, f"move_path: ur_rtde's control script, re-uploaded with the path, was not running within "
                        f"{timeout_s:.1f} s (did the controller refuse to compile it? see its log); the program "
                        "was stopped so the arm cannot start the path late, and motion control reopens on the "
                        "next move") from exc

    def _tcp_pose(self) -> NDArray[np.float64]:
        return pose_from_ur(self._stream.sample().getActualTCPPose())

    def check_targets(self, targets_tcp: Sequence[NDArray[np.float64]]) -> None:
        """Raise ReachError for a TCP target (4x4, mm) whose flange lies beyond the reach, if one is set."""
        if self.reach is not None:
            offset = self._T_flange_tcp()
            check_reach(self.reach, targets_tcp, offset if offset is not None else np.eye(4))

    # ----- watching a move ------------------------------------------------------------------------------
    def run(self, action: str, start: Callable[[], bool], T_target: NDArray[np.float64], estimate_s: float) -> None:
        """Start a move with ``start()`` and watch it until the arm is steady at ``T_target``.

        Raises:
            ConnectionLost: the link dropped and was rebuilt meanwhile (the caller decides to resume).
            ProtectiveStopError, EmergencyStopError, ArmFault: the arm stopped, or stopped short.
            DeviceTimeoutError: the stream stalled, or no arrival within twice the estimate plus 10 s.
        """
        if self.teach:
            raise ArmFault(DEVICE, f"{action}: the arm is in teach mode; leave it first")
        self._readiness.ready_control(action)
        reconnects = self._link.reconnects
        if not start():
            self._readiness.raise_for_state(action)
        allowed_s = 2.0 * estimate_s + 10.0
        deadline = time.monotonic() + allowed_s
        arrived_since: float | None = None
        first = True  # the first sample must postdate start(): moveL(path) re-uploads the script
        while True:
            try:
                receive = self._stream.sample(fresh=first)
                first = False
            except DeviceTimeoutError:
                self.stop_best_effort()  # the command path may still work while the stream is stalled
                raise
            if self._link.reconnects != reconnects:
                raise ConnectionLost()
            if blocks_motion(receive):
                self._readiness.raise_for_state(action)
            running = int(receive.getRuntimeState()) == RuntimeState.PLAYING
            busy = not is_steady(receive.getActualTCPSpeed())
            T_actual = pose_from_ur(receive.getActualTCPPose())
            if self.at(T_actual, T_target) and not busy:
                return
            if not running:
                raise ArmFault(DEVICE, f"{action}: the control script stopped before the arm arrived "
                                       "(stopped from the pendant or dashboard?)")
            now = time.monotonic()
            if busy:
                arrived_since = None
            else:
                arrived_since = arrived_since or now
                if now - arrived_since > self._settle_timeout_s:
                    raise ArmFault(DEVICE, f"{action}: the arm stopped "
                                           f"{np.linalg.norm(T_actual[:3, 3] - T_target[:3, 3]):.2f} mm from "
                                           "the target")
            if now > deadline:
                self.stop_best_effort()
                raise DeviceTimeoutError(DEVICE, f"{action}: no arrival within {allowed_s:.0f} s")
            time.sleep(POLL_S)

    def at(self, T_actual: NDArray[np.float64], T_target: NDArray[np.float64]) -> bool:
        """Whether ``T_actual`` is within the position and angle tolerances of ``T_target`` (4x4, mm)."""
        return bool(np.linalg.norm(T_actual[:3, 3] - T_target[:3, 3]) <= self._pos_tol_mm
                    and rotation_angle_deg(T_actual[:3, :3], T_target[:3, :3]) <= self._ang_tol_deg)

    # ----- stopping -------------------------------------------------------------------------------------
    def stop(self) -> None:
        """Decelerate to rest (stopL) and return once stopped; a no-op if the control script is not running.

        Raises:
            DeviceTimeoutError, DeviceNotConnectedError: the control interface did not answer.
        """
        link = self._link
        if not link.control_alive() or not link.ctl("isProgramRunning"):
            return
        link.ctl("stopL", mm_to_m(self._stop_decel_mm_s2), False)

    def stop_best_effort(self) -> None:
        """Ask for a stop without waiting long for the answer (used while already failing)."""
        try:
            if self._link.control_alive():
                self._link.ctl("stopL", mm_to_m(self._stop_decel_mm_s2), True, timeout_s=0.5)
        except (DeviceTimeoutError, DeviceNotConnectedError, ArmFault) as exc:
            log.warning("could not confirm a stop of arm %s: %s", self._link.host, exc)

    def set_teach_mode(self, enabled: bool) -> None:
        """Enter or leave teach mode (the arm can be pushed by hand; moves are refused meanwhile)."""
        self._readiness.ready_control("teach mode")
        if not self._link.ctl("teachMode" if enabled else "endTeachMode"):
            self._readiness.raise_for_state("teach mode")
        self.teach = enabled
