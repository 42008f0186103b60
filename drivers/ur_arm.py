"""The real UR arm, over ur_rtde: ``URArm`` implements ``ArmPort``.

Three ur_rtde clients do the work: ``DashboardClient`` (modes, power, brakes, unlocking),
``RTDEReceiveInterface`` (the state stream: pose, modes, safety bits, runtime state) and
``RTDEControlInterface`` (the uploaded control script that executes moves). Poses cross into UR units
only through ``drivers.ur_units``.

Why moves are asynchronous: ur_rtde's blocking ``moveL`` holds the Python GIL for the whole move and
only notices a dead link after its 300 s execution timeout. So the driver starts every move with
``asynchronous=True`` and watches it from Python on the receive stream, with its own deadlines: it
raises at once on a protective stop or e-stop, notices a stalled or dropped stream, and only returns
once the arm is steady at the target pose.

Nothing here powers the arm or releases its brakes unless the operator asks (``power_on()``,
``release_brakes()``), and nothing unlocks a protective stop unless ``unlock_protective_stop()`` is
called after the operator confirmed that the cell is safe.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import invert, rotation_angle_deg
from drivers.connection import released_on_failure
from drivers.errors import (
    ArmFault,
    DeviceNotConnectedError,
    DeviceTimeoutError,
)
from drivers.ports import ArmStatus, PathWaypoint, Tool
from drivers.ur_checks import (
    blocks_motion,
    check_motion_limits,
    check_reach,
    is_steady,
    segment_time,
    state_error,
)
from drivers.ur_codes import RobotMode, RuntimeState, SafetyMode, robot_mode_name, safety_mode_name
from drivers.ur_control_process import ControlProcess, ControlProcessError
from drivers.ur_units import mm_to_m, pose_from_ur, pose_to_ur
from motion.reach import ReachSphere

log = logging.getLogger(__name__)

DEVICE = "arm"
DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT = 29999, 30004, 30003
_POLL_S = 0.004
__all__ = ["ReachSphere", "URArm"]


class _ConnectionLost(Exception):
    """Internal: the link dropped and was rebuilt while a motion was being watched."""


class URArm:
    """A Universal Robots arm (e-Series or CB3) reached over the network with ur_rtde.

    Args:
        host: the controller's address.
        connect_timeout_s: deadline for reaching each controller port, and for the dashboard.
        tcp_offsets: the known tools' poses on the flange (4x4, mm); used to recognise the tool the
            controller has set when the driver connects (``current_tool``).
        frequency_hz: RTDE stream rate asked of the controller (125 is plenty without servoing).
        reconnect_attempts: how many times a dropped link is rebuilt before giving up.
        stale_after_s: the state stream counts as stalled when its timestamp has not advanced for this long.
        position_tolerance_mm, angle_tolerance_deg: how close "arrived at the target" must be.
        settle_timeout_s: how long after a move's end the pose may take to settle within tolerance.
        reach: if given, targets beyond it raise ``ReachError`` before anything moves.
        mode_timeout_s: deadline for power-on, brake release and unlock to take effect.
        stop_decel_mm_s2: deceleration used by ``stop()``.
    """

    def __init__(
        self,
        host: str,
        *,
        connect_timeout_s: float = 5.0,
        tcp_offsets: Mapping[Tool, NDArray[np.float64]] | None = None,
        frequency_hz: float = 125.0,
        reconnect_attempts: int = 3,
        reconnect_backoff_s: float = 0.5,
        stale_after_s: float = 1.0,
        position_tolerance_mm: float = 0.1,
        angle_tolerance_deg: float = 0.05,
        settle_timeout_s: float = 2.0,
        reach: ReachSphere | None = None,
        mode_timeout_s: float = 30.0,
        stop_decel_mm_s2: float = 2000.0,
    ) -> None:
        self.host = host
        self._connect_timeout_s = connect_timeout_s
        self._tcp_offsets = {tool: np.asarray(T, float) for tool, T in (tcp_offsets or {}).items()}
        self._frequency_hz = frequency_hz
        self._reconnect_attempts = reconnect_attempts
        self._reconnect_backoff_s = reconnect_backoff_s
        self._stale_after_s = stale_after_s
        self._pos_tol_mm = position_tolerance_mm
        self._ang_tol_deg = angle_tolerance_deg
        self._settle_timeout_s = settle_timeout_s
        self._reach = reach
        self._mode_timeout_s = mode_timeout_s
        self._stop_decel_mm_s2 = stop_decel_mm_s2
        self._dashboard: Any = None
        self._receive: Any = None
        self._control: ControlProcess | None = None
        self._T_flange_tcp: NDArray[np.float64] | None = None
        self._tool: Tool | None = None
        self._teach = False
        self._last_ts = math.nan
        self._last_ts_wall = 0.0
        self._last_poll_wall = 0.0
        self._lost: str | None = None  # why the link is gone, once reconnecting has given up
        self.reconnects = 0

    # ----- connection ------------------------------------------------------------------------------
    def __enter__(self) -> Self:
        with released_on_failure(self._close_clients):
            self._connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self._close_clients()

    def _probe(self, port: int) -> None:
        """Reach ``port`` within the connect deadline, so a dead host fails fast, not after minutes."""
        try:
            with socket.create_connection((self.host, port), timeout=self._connect_timeout_s):
                pass
        except TimeoutError as exc:
            raise DeviceTimeoutError(DEVICE, f"{self.host}:{port} did not answer within "
                                             f"{self._connect_timeout_s:.1f} s") from exc
        except OSError as exc:
            raise DeviceNotConnectedError(DEVICE, f"cannot reach {self.host}:{port}: {exc}") from exc

    def _connect(self) -> None:
        import dashboard_client
        import rtde_receive

        for port in (DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT):
            self._probe(port)
        dashboard = dashboard_client.DashboardClient(self.host)
        self._dashboard = dashboard
        try:
            dashboard.connect(int(self._connect_timeout_s * 1000))
        except RuntimeError as exc:
            raise DeviceNotConnectedError(DEVICE, f"dashboard on {self.host}: {exc}") from exc
        if not dashboard.isConnected():
            raise DeviceNotConnectedError(DEVICE, f"dashboard on {self.host} did not accept a connection")
        try:
            self._receive = rtde_receive.RTDEReceiveInterface(self.host, self._frequency_hz)
        except RuntimeError as exc:
            raise DeviceNotConnectedError(DEVICE, f"RTDE stream from {self.host}: {exc}") from exc
        self._last_ts = math.nan
        if self._robot_mode() == RobotMode.RUNNING and self._safety_mode() == SafetyMode.NORMAL:
            self._open_control()
        else:
            log.info("arm %s is %s/%s: motion control opens once it runs", self.host,
                     robot_mode_name(self._robot_mode()), safety_mode_name(self._safety_mode()))

    def _open_control(self) -> None:
        """Start the control interface (it uploads ur_rtde's control script) and learn the TCP offset."""
        try:
            self._control = ControlProcess(self.host, self._frequency_hz,
                                           start_timeout_s=self._connect_timeout_s + 10.0)
        except ControlProcessError as exc:
            raise DeviceNotConnectedError(DEVICE, f"control interface on {self.host}: {exc}") from exc
        if self._T_flange_tcp is None:
            offset = self._ctl("getTCPOffset")
            if len(offset) != 6:
                raise ArmFault(DEVICE, "the controller did not report its TCP offset")
            self._T_flange_tcp = pose_from_ur(offset)
            self._tool = self._recognise_tool(self._T_flange_tcp)
        else:
            self._reassert_tcp()

    def _reassert_tcp(self) -> None:
        """Set the known TCP offset again (after a new script), so flange_pose() stays exact."""
        if self._T_flange_tcp is None:
            return
        if not self._ctl("setTcp", pose_to_ur(self._T_flange_tcp)):
            self._raise_for_state("restore the TCP offset")
        self._stream(fresh=True)

    def _ctl(self, name: str, *args: Any, timeout_s: float = 10.0) -> Any:
        """Call the control interface; a dead or wedged control process is discarded.

        Raises:
            DeviceTimeoutError: no answer within ``timeout_s`` (the process was killed).
            DeviceNotConnectedError: there is no control process, or it died.
            ArmFault: ur_rtde raised inside the call.
        """
        control = self._control
        if control is None:
            raise DeviceNotConnectedError(DEVICE, f"{name}: motion control is not open")
        try:
            return control.call(name, *args, timeout_s=timeout_s)
        except ControlProcessError as exc:
            if exc.remote:
                raise ArmFault(DEVICE, f"{name}: {exc}") from exc
            control.kill()
            self._control = None
            if exc.timeout:
                raise DeviceTimeoutError(DEVICE, f"{name}: {exc}") from exc
            raise DeviceNotConnectedError(DEVICE, f"{name}: {exc}") from exc

    def _recognise_tool(self, T_flange_tcp: NDArray[np.float64]) -> Tool | None:
        for tool, T in self._tcp_offsets.items():
            if (np.linalg.norm(T[:3, 3] - T_flange_tcp[:3, 3]) < 0.01
                    and rotation_angle_deg(T[:3, :3], T_flange_tcp[:3, :3]) < 0.01):
                return tool
        return None

    def _close_clients(self, polite: bool = True) -> None:
        """Disconnect whatever is open, control first; never raises (each takes ~0.5 s).

        ``polite=False`` kills the control process instead of disconnecting it (the link is gone anyway).
        """
        control, self._control = self._control, None
        if control is not None:
            if polite:
                control.close()
            else:
                control.kill()
        for attr in ("_receive", "_dashboard"):
            client = getattr(self, attr)
            setattr(self, attr, None)
            if client is None:
                continue
            try:
                client.disconnect()
            except Exception as exc:  # closing must not mask the original error
                log.warning("closing %s failed: %s", attr.strip("_"), exc)

    def _rebuild(self) -> None:
        """Throw every client away and connect afresh, with bounded retries.

        Raises:
            DeviceNotConnectedError: the controller could not be reached after every attempt.
        """
        last: Exception | None = None
        for attempt in range(self._reconnect_attempts):
            self._close_clients(polite=False)
            try:
                self._connect()
                self._lost = None
                self.reconnects += 1
                log.warning("reconnected to arm %s (attempt %d)", self.host, attempt + 1)
                return
            except (DeviceNotConnectedError, DeviceTimeoutError, RuntimeError, OSError) as exc:
                last = exc
                time.sleep(self._reconnect_backoff_s * (2**attempt))
        self._close_clients(polite=False)
        self._lost = (f"lost the link to {self.host} and {self._reconnect_attempts} reconnect attempts failed: "
                      f"{last}")
        raise DeviceNotConnectedError(DEVICE, self._lost)

    # ----- the state stream ---------------------------------------------------------------------------
    def _stream(self, fresh: bool = False) -> Any:
        """The receive interface with recent data; rebuilds a dropped link.

        "Recent": the stream's timestamp was seen to change within the last ``stale_after_s``, so data
        is at most about twice that old. With ``fresh``, waits for a sample taken after this call began
        (needed right after a command or a fault, when the last sample may predate its effect); that
        costs up to two stream periods.

        Raises:
            DeviceTimeoutError: the stream is connected but has stopped delivering.
            DeviceNotConnectedError: not connected, or the link could not be restored.
        """
        if self._receive is None:
            if self._dashboard is None:
                raise DeviceNotConnectedError(DEVICE, self._lost or "not connected; use the arm as a context manager")
            self._rebuild()
        start = time.monotonic()
        # If we were watching the stream a moment ago, "unchanged since _last_ts_wall" is a measured
        # silence; otherwise give the stream a full stale_after_s from now to show a new sample.
        silent_since = self._last_ts_wall if start - self._last_poll_wall < 0.1 else start
        # Two new samples guarantee one generated after this call began (the first may have been in flight).
        needed = 2 if fresh else 0
        seen = self._receive.getTimestamp()
        while True:
            receive = self._receive
            if not receive.isConnected():
                log.warning("RTDE stream from %s dropped", self.host)
                self._rebuild()
                receive, needed = self._receive, 0  # a new connection's samples are all new
                seen = receive.getTimestamp()
                silent_since = time.monotonic()
            ts = receive.getTimestamp()
            now = time.monotonic()
            self._last_poll_wall = now
            if ts != self._last_ts:
                self._last_ts, self._last_ts_wall = ts, now
                silent_since = now
            if ts != seen:
                seen, needed = ts, needed - 1
            if needed <= 0 and now - self._last_ts_wall < self._stale_after_s:
                return receive
            if now - silent_since > self._stale_after_s:
                raise DeviceTimeoutError(DEVICE, f"no RTDE data from {self.host} for "
                                                 f"{now - self._last_ts_wall:.1f} s")
            time.sleep(_POLL_S)

    def _robot_mode(self, fresh: bool = False) -> int:
        return int(self._stream(fresh).getRobotMode())

    def _safety_mode(self) -> int:
        return int(self._stream().getSafetyMode())

    def status(self) -> ArmStatus:
        receive = self._stream()
        return ArmStatus(
            mode=robot_mode_name(int(receive.getRobotMode())),
            safety=safety_mode_name(int(receive.getSafetyMode())),
            protective_stop=bool(receive.isProtectiveStopped()),
            emergency_stop=bool(receive.isEmergencyStopped()),
            steady=is_steady(receive.getActualTCPSpeed()),
            time_s=float(receive.getTimestamp()),
        )

    def tcp_pose(self) -> NDArray[np.float64]:
        return pose_from_ur(self._stream().getActualTCPPose())

    def flange_pose(self) -> NDArray[np.float64]:
        """T_base_flange (4x4, mm): the controller's TCP pose with the TCP offset this driver set removed.

        Raises:
            ArmFault: the TCP offset is not known yet (the arm has not run since connecting).
        """
        T_tcp = self.tcp_pose()
        if self._T_flange_tcp is None:
            raise ArmFault(DEVICE, "the TCP offset is unknown until the arm runs; power it on first")
        return T_tcp @ invert(self._T_flange_tcp)

    @property
    def current_tool(self) -> Tool | None:
        """The selected tool, or None if the controller's TCP matched none of ``tcp_offsets``."""
        return self._tool

    @property
    def T_flange_tcp(self) -> NDArray[np.float64] | None:
        """The TCP offset in force on the controller (4x4, mm), as far as this driver knows."""
        return None if self._T_flange_tcp is None else self._T_flange_tcp.copy()

    # ----- readiness --------------------------------------------------------------------------------------
    def _raise_for_state(self, action: str) -> None:
        """Raise the error that explains why ``action`` cannot run or did not succeed."""
        raise state_error(self._stream(fresh=True), action)

    def _ready_control(self, action: str) -> None:
        """Make sure the arm may move now and the control script runs; raises the reason if not."""
        receive = self._stream(fresh=True)
        if blocks_motion(receive):
            raise state_error(receive, action)
        if self._control is None or not self._control.alive():
            self._open_control()
        elif not self._ctl("isConnected"):
            self._rebuild()
            if self._control is None:
                self._open_control()
        if int(self._stream().getRuntimeState()) != RuntimeState.PLAYING or not self._ctl("isProgramRunning"):
            raise ArmFault(DEVICE, f"{action}: the control script is not running (stopped from the pendant or "
                                   "the dashboard?); call restart_control_script() once the operator agrees",
                           code="SCRIPT_STOPPED")

    def restart_control_script(self) -> None:
        """Upload ur_rtde's control script again, after someone stopped it (operator's request only).

        ``unlock_protective_stop()`` and ``release_brakes()`` do this themselves.

        Raises:
            ProtectiveStopError, EmergencyStopError, ArmFault: the arm cannot run a program now.
        """
        receive = self._stream(fresh=True)
        if (receive.isEmergencyStopped() or receive.isProtectiveStopped()
                or int(receive.getRobotMode()) != RobotMode.RUNNING):
            self._raise_for_state("restart the control script")
        self._restart_script()

    def _restart_script(self) -> None:
        """Re-upload the control script and wait until it runs (opens control first if needed)."""
        if self._control is None or not self._control.alive():
            self._open_control()
            return
        self._ctl("reuploadScript", timeout_s=self._mode_timeout_s)
        deadline = time.monotonic() + self._mode_timeout_s
        while not self._ctl("isProgramRunning"):
            if time.monotonic() > deadline:
                raise ArmFault(DEVICE, "the control script did not start after re-uploading it")
            time.sleep(0.01)
        self._reassert_tcp()

    # ----- motion --------------------------------------------------------------------------------------
    def select_tool(self, tool: Tool, T_flange_tool: NDArray[np.float64]) -> None:
        """Set the controller's TCP to ``T_flange_tool`` (4x4, mm) and remember it as ``tool``.

        Raises:
            ValueError: ``T_flange_tool`` is not a rigid transform.
            ProtectiveStopError, EmergencyStopError, ArmFault: the controller cannot take it now.
        """
        pose = pose_to_ur(T_flange_tool)
        self._ready_control(f"select {tool.value}")
        if not self._ctl("setTcp", pose):
            self._raise_for_state(f"select {tool.value}")
        self._T_flange_tcp = np.array(T_flange_tool, dtype=float)
        self._tool = tool
        # Let the stream catch up, so no later pose read pairs an old TCP with the new offset.
        self._stream(fresh=True)

    def _check_reach(self, targets_tcp: Sequence[NDArray[np.float64]]) -> None:
        if self._reach is not None:
            offset = self._T_flange_tcp if self._T_flange_tcp is not None else np.eye(4)
            check_reach(self._reach, targets_tcp, offset)

    def move_linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        check_motion_limits(speed_mm_s, accel_mm_s2, 0.0)
        target = pose_to_ur(T_base_tcp)
        self._check_reach([T_base_tcp])
        estimate = segment_time(self.tcp_pose(), T_base_tcp, speed_mm_s, accel_mm_s2)

        def start() -> bool:
            return bool(self._ctl("moveL", target, mm_to_m(speed_mm_s), mm_to_m(accel_mm_s2), True))

        try:
            self._run_motion("move_linear", start, T_base_tcp, estimate)
        except _ConnectionLost:
            # The arm stopped somewhere on the straight line to the target; resuming it stays on that line.
            log.warning("link to %s dropped during a linear move; resuming it once", self.host)
            try:
                self._run_motion("move_linear", start, T_base_tcp, estimate)
            except _ConnectionLost as exc:
                raise DeviceNotConnectedError(DEVICE, "the link dropped twice during one linear move") from exc

    def move_path(self, waypoints: Sequence[PathWaypoint]) -> None:
        """Move through ``waypoints`` (blended where ``blend_mm`` > 0) with ur_rtde's ``moveL(path)``.

        Not resumed after a dropped link: restarting from the first waypoint would retrace the path.

        Raises:
            ValueError: empty path, or a speed, acceleration or blend outside the controller's limits.
            ReachError, ProtectiveStopError, EmergencyStopError, ArmFault, DeviceTimeoutError,
            DeviceNotConnectedError.
        """
        if not waypoints:
            raise ValueError("a path needs at least one waypoint")
        rows = []
        for wp in waypoints:
            check_motion_limits(wp.speed_mm_s, wp.accel_mm_s2, wp.blend_mm)
            rows.append([*pose_to_ur(wp.T_base_tcp), mm_to_m(wp.speed_mm_s), mm_to_m(wp.accel_mm_s2),
                         mm_to_m(wp.blend_mm)])
        rows[-1][8] = 0.0  # the path ends at rest on its last waypoint
        self._check_reach([wp.T_base_tcp for wp in waypoints])
        previous = self.tcp_pose()
        estimate = 0.0
        for wp in waypoints:
            estimate += segment_time(previous, wp.T_base_tcp, wp.speed_mm_s, wp.accel_mm_s2)
            previous = wp.T_base_tcp
        try:
            self._run_motion("move_path", lambda: bool(self._ctl("moveL", rows, True)), waypoints[-1].T_base_tcp,
                             estimate)
        except _ConnectionLost as exc:
            raise ArmFault(DEVICE, "the link dropped during a path move and was restored; the arm stopped "
                                   "part-way and the path was not resumed") from exc


    def _run_motion(self, action: str, start: Callable[[], bool], T_target: NDArray[np.float64],
                    estimate_s: float) -> None:
        if self._teach:
            raise ArmFault(DEVICE, f"{action}: the arm is in teach mode; leave it first")
        self._ready_control(action)
        reconnects = self.reconnects
        if not start():
            self._raise_for_state(action)
        allowed_s = 2.0 * estimate_s + 10.0
        deadline = time.monotonic() + allowed_s
        arrived_since: float | None = None
        first = True  # the first sample must postdate start(): moveL(path) re-uploads the script
        while True:
            try:
                receive = self._stream(fresh=first)
                first = False
            except DeviceTimeoutError:
                self._stop_best_effort()  # the command path may still work while the stream is stalled
                raise
            if self.reconnects != reconnects:
                raise _ConnectionLost()
            if blocks_motion(receive):
                self._raise_for_state(action)
            running = int(receive.getRuntimeState()) == RuntimeState.PLAYING
            busy = not is_steady(receive.getActualTCPSpeed())
            at_target = self._at(pose_from_ur(receive.getActualTCPPose()), T_target)
            if at_target and not busy:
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
                    T = pose_from_ur(receive.getActualTCPPose())
                    raise ArmFault(DEVICE, f"{action}: the arm stopped "
                                           f"{np.linalg.norm(T[:3, 3] - T_target[:3, 3]):.2f} mm from the target")
            if now > deadline:
                self._stop_best_effort()
                raise DeviceTimeoutError(DEVICE, f"{action}: no arrival within {allowed_s:.0f} s")
            time.sleep(_POLL_S)

    def _at(self, T_actual: NDArray[np.float64], T_target: NDArray[np.float64]) -> bool:
        return bool(np.linalg.norm(T_actual[:3, 3] - T_target[:3, 3]) <= self._pos_tol_mm
                    and rotation_angle_deg(T_actual[:3, :3], T_target[:3, :3]) <= self._ang_tol_deg)

    def stop(self) -> None:
        """Decelerate to rest (stopL) and return once stopped; a no-op if the control script is not running.

        Raises:
            DeviceTimeoutError, DeviceNotConnectedError: the control interface did not answer.
        """
        control = self._control
        if control is None or not control.alive() or not self._ctl("isProgramRunning"):
            return
        self._ctl("stopL", mm_to_m(self._stop_decel_mm_s2), False)

    def _stop_best_effort(self) -> None:
        """Ask for a stop without waiting long for the answer (used while already failing)."""
        try:
            if self._control is not None and self._control.alive():
                self._ctl("stopL", mm_to_m(self._stop_decel_mm_s2), True, timeout_s=0.5)
        except (DeviceTimeoutError, DeviceNotConnectedError, ArmFault) as exc:
            log.warning("could not confirm a stop of arm %s: %s", self.host, exc)

    def set_teach_mode(self, enabled: bool) -> None:
        """Enter or leave teach mode (the arm can be pushed by hand; moves are refused meanwhile)."""
        self._ready_control("teach mode")
        ok = self._ctl("teachMode" if enabled else "endTeachMode")
        if not ok:
            self._raise_for_state("teach mode")
        self._teach = enabled

    # ----- operator actions ----------------------------------------------------------------------------
    def _dashboard_call(self, command: str) -> str:
        """Send one dashboard line and return the answer; reconnects the dashboard once if it dropped."""
        for attempt in (1, 2):
            dashboard = self._dashboard
            if dashboard is None:
                raise DeviceNotConnectedError(DEVICE, "not connected; use the arm as a context manager")
            try:
                dashboard.send(command + "\n")
                return str(dashboard.receive()).strip()
            except RuntimeError as exc:
                if attempt == 2:
                    raise DeviceNotConnectedError(DEVICE, f"dashboard on {self.host}: {exc}") from exc
                dashboard.disconnect()
                dashboard.connect(int(self._connect_timeout_s * 1000))
        raise AssertionError("unreachable")

    def _wait_for(self, what: str, done: Callable[[], bool]) -> None:
        deadline = time.monotonic() + self._mode_timeout_s
        while not done():
            if self._stream(fresh=True).isEmergencyStopped():
                self._raise_for_state(what)
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(DEVICE, f"{what} did not complete within {self._mode_timeout_s:.0f} s")
            time.sleep(0.01)

    def power_on(self) -> None:
        """Power the arm on (operator's request only); returns once it is IDLE (brakes still on).

        Raises:
            EmergencyStopError: the e-stop is still pressed.
            DeviceTimeoutError: the arm did not power up in time.
        """
        if self._robot_mode(fresh=True) in (RobotMode.IDLE, RobotMode.RUNNING):
            return
        self._dashboard_call("power on")
        self._wait_for("power on", lambda: self._robot_mode() in (RobotMode.IDLE, RobotMode.RUNNING))

    def release_brakes(self) -> None:
        """Release the brakes (operator's request only); returns once the arm is RUNNING and controllable.

        Raises:
            EmergencyStopError: the e-stop is still pressed.
            DeviceTimeoutError: the arm did not reach RUNNING in time.
        """
        if self._robot_mode(fresh=True) != RobotMode.RUNNING:
            self._dashboard_call("brake release")
            self._wait_for("brake release", lambda: self._robot_mode() == RobotMode.RUNNING)
        self._dashboard_call("close safety popup")
        if self._control is None or not self._control.alive() or not self._ctl("isProgramRunning"):
            self._restart_script()

    def unlock_protective_stop(self) -> None:
        """Clear a protective stop. Call only after the operator has confirmed that the cell is safe.

        Raises:
            ArmFault: the controller refused (for example, within 5 s of the stop); carries its answer.
            DeviceTimeoutError: the safety status did not return to NORMAL in time.
        """
        if not self._stream(fresh=True).isProtectiveStopped():
            return
        reply = self._dashboard_call("unlock protective stop")
        if reply != "Protective stop releasing":
            raise ArmFault(DEVICE, f"the controller refused to unlock the protective stop: {reply}",
                           code="UNLOCK_REFUSED")
        self._dashboard_call("close safety popup")
        self._wait_for("unlock", lambda: int(self._stream().getSafetyMode()) == SafetyMode.NORMAL)
        self._teach = False
        self._restart_script()
