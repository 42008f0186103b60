"""The real UR arm, over ur_rtde: ``URArm`` implements ``ArmPort``.

``URArm`` composes small parts, one job each:

- ``drivers.ur_link``: the three ur_rtde clients (connect, probe, rebuild, close; the control call);
- ``drivers.ur_dashboard``: dashboard lines, with the client's errors mapped to device errors;
- ``drivers.ur_stream``: the RTDE state stream, fresh samples only, stalls and drops noticed;
- ``drivers.ur_readiness``: robot and safety mode, the script running, the operator's actions;
- ``drivers.ur_motion``: running a move, watching it, its deadline and the arrival check.

Poses cross into UR units (metres, rotation vectors) only through ``drivers.ur_units``.

Nothing here powers the arm or releases its brakes unless the operator asks (``power_on()``,
``release_brakes()``), and nothing unlocks a protective stop unless ``unlock_protective_stop()`` is
called after the operator confirmed that the cell is safe.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Self

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import invert, rotation_angle_deg
from drivers.connection import released_on_failure
from drivers.errors import ArmFault
from drivers.ports import ArmStatus, Contact, Tool
from drivers.ur_checks import blocks_motion, is_steady
from drivers.ur_codes import robot_mode_name, safety_mode_name
from drivers.ur_contact import ContactMover, ContactUnsupportedError
from drivers.ur_link import URLink
from drivers.ur_motion import MotionSupervisor
from drivers.ur_readiness import Readiness
from drivers.ur_stream import StateStream
from drivers.ur_units import pose_from_ur, pose_to_ur
from motion.reach import ReachSphere
from motion.waypoint import Waypoint

log = logging.getLogger(__name__)

DEVICE = "arm"
__all__ = ["ContactUnsupportedError", "ReachSphere", "URArm"]


class URArm:
    """A Universal Robots arm (e-Series or CB3) reached over the network with ur_rtde.

    Args:
        host: the controller's address.
        connect_timeout_s: deadline for reaching each controller port, and for the dashboard.
        tcp_offsets: the known tools' poses on the flange (4x4, mm); used to recognise the tool the
            controller has set when the driver connects (``current_tool``).
        frequency_hz: RTDE stream rate asked of the controller (125 is plenty without servoing).
        reconnect_attempts: how many times a dropped link is rebuilt before giving up.
        reconnect_backoff_s: the pause before the second attempt; it doubles for each later one.
        stale_after_s: the state stream counts as stalled when its timestamp has not advanced for this long.
        position_tolerance_mm, angle_tolerance_deg: how close "arrived at the target" must be.
        settle_timeout_s: how long after a move's end the pose may take to settle within tolerance.
        reach: if given, targets beyond it raise ``ReachError`` before anything moves.
        mode_timeout_s: deadline for power-on, brake release and unlock to take effect.
        stop_decel_mm_s2: deceleration used by ``stop()``.
        path_start_timeout_s: deadline for a path move's script re-upload to run (ur_rtde has none).
        upper_range_registers: use RTDE registers 24..47 instead of 0..23, when a fieldbus adapter
            (EtherNet/IP, PROFINET, MODBUS) configured on the controller holds the lower ones.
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
        path_start_timeout_s: float = 5.0,
        upper_range_registers: bool = False,
    ) -> None:
        self.host = host
        self._tcp_offsets = {tool: np.asarray(T, float) for tool, T in (tcp_offsets or {}).items()}
        self._T_flange_tcp: NDArray[np.float64] | None = None
        self._tool: Tool | None = None
        self._link = URLink(host, connect_timeout_s=connect_timeout_s, frequency_hz=frequency_hz,
                            reconnect_attempts=reconnect_attempts, reconnect_backoff_s=reconnect_backoff_s,
                            upper_range_registers=upper_range_registers, on_connected=self._on_connected)
        self._stream = StateStream(self._link, stale_after_s)
        self._readiness = Readiness(self._link, self._stream, open_control=self._open_control,
                                    after_restart=self._reassert_tcp, mode_timeout_s=mode_timeout_s)
        self._motion = MotionSupervisor(
            self._link, self._stream, self._readiness, T_flange_tcp=lambda: self._T_flange_tcp, reach=reach,
            position_tolerance_mm=position_tolerance_mm, angle_tolerance_deg=angle_tolerance_deg,
            settle_timeout_s=settle_timeout_s, stop_decel_mm_s2=stop_decel_mm_s2,
            path_start_timeout_s=path_start_timeout_s)
        self._contact = ContactMover(self._link, self._stream, self._readiness, self._motion)

    # ----- connection ------------------------------------------------------------------------------------
    def __enter__(self) -> Self:
        with released_on_failure(self._link.close):
            self._link.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self._link.close()

    @property
    def reconnects(self) -> int:
        """How many times a dropped link has been rebuilt since this arm was created."""
        return self._link.reconnects

    def _on_connected(self) -> None:
        """After every (re)connect: open motion control if the arm may move now, else wait for the operator."""
        self._stream.reset()
        receive = self._stream.sample()
        if not blocks_motion(receive):
            self._open_control()
        else:
            log.info("arm %s is %s/%s: motion control opens once it runs", self.host,
                     robot_mode_name(int(receive.getRobotMode())), safety_mode_name(int(receive.getSafetyMode())))

    def _open_control(self) -> None:
        """Start the control interface and learn the TCP offset (first time) or set it again (after)."""
        self._link.open_control()
        if self._T_flange_tcp is None:
            offset = self._link.ctl("getTCPOffset")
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
        if not self._link.ctl("setTcp", pose_to_ur(self._T_flange_tcp)):
            self._readiness.raise_for_state("restore the TCP offset")
        self._stream.sample(fresh=True)

    def _recognise_tool(self, T_flange_tcp: NDArray[np.float64]) -> Tool | None:
        for tool, T in self._tcp_offsets.items():
            if (np.linalg.norm(T[:3, 3] - T_flange_tcp[:3, 3]) < 0.01
                    and rotation_angle_deg(T[:3, :3], T_flange_tcp[:3, :3]) < 0.01):
                return tool
        return None

    # ----- state -------------------------------------------------------------------------------------------
    def status(self) -> ArmStatus:
        receive = self._stream.sample()
        return ArmStatus(
            mode=robot_mode_name(int(receive.getRobotMode())),
            safety=safety_mode_name(int(receive.getSafetyMode())),
            protective_stop=bool(receive.isProtectiveStopped()),
            emergency_stop=bool(receive.isEmergencyStopped()),
            steady=is_steady(receive.getActualTCPSpeed()),
            time_s=float(receive.getTimestamp()),
        )

    def tcp_pose(self) -> NDArray[np.float64]:
        return pose_from_ur(self._stream.sample().getActualTCPPose())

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

    # ----- motion ------------------------------------------------------------------------------------------
    def select_tool(self, tool: Tool, T_flange_tool: NDArray[np.float64]) -> None:
        """Set the controller's TCP to ``T_flange_tool`` (4x4, mm) and remember it as ``tool``.

        Raises:
            ValueError: ``T_flange_tool`` is not a rigid transform.
            ProtectiveStopError, EmergencyStopError, ArmFault: the controller cannot take it now.
        """
        pose = pose_to_ur(T_flange_tool)
        self._readiness.ready_control(f"select {tool.value}")
        if not self._link.ctl("setTcp", pose):
            self._readiness.raise_for_state(f"select {tool.value}")
        self._T_flange_tcp = np.array(T_flange_tool, dtype=float)
        self._tool = tool
        # Let the stream catch up, so no later pose read pairs an old TCP with the new offset.
        self._stream.sample(fresh=True)

    def move_linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        """Move the TCP in a straight line to ``T_base_tcp`` (4x4, mm) at mm/s and mm/s²; blocks until arrived.

        A link dropped mid-move is rebuilt and the move resumed once (it stays on its line).

        Raises:
            ValueError: a bad target, speed or acceleration (nothing moved).
            ReachError, ProtectiveStopError, EmergencyStopError, ArmFault, DeviceTimeoutError,
            DeviceNotConnectedError.
        """
        self._motion.linear(T_base_tcp, speed_mm_s, accel_mm_s2)

    def move_path(self, waypoints: Sequence[Waypoint]) -> None:
        """Move through ``waypoints`` (blended where ``blend_mm`` > 0) with ur_rtde's ``moveL(path)``.

        Not resumed after a dropped link: restarting from the first waypoint would retrace the path.

        Raises:
            ValueError: empty path, a speed, acceleration or blend outside the controller's limits, or
                a blend radius over half of a segment it joins (the blends would overlap).
            ReachError, ProtectiveStopError, EmergencyStopError, ArmFault, DeviceTimeoutError,
            DeviceNotConnectedError.
        """
        self._motion.path(waypoints)

    def move_until_contact(self, T_base_tcp_end: NDArray[np.float64], speed_mm_s: float,
                           accel_mm_s2: float) -> Contact:
        """Move the TCP straight towards ``T_base_tcp_end`` (4x4, mm) at mm/s and mm/s², ending at the first
        contact (``ContactSensingArm``); blocks until the arm is still. ``Contact.T_base_tcp`` is where it
        rests: on a contact, where the contact began (the controller moves back there after braking).

        Uses ur_rtde's contact detection with an ordinary ``moveL``, so the travel never passes the end
        pose (see ``drivers.ur_contact``). Not resumed after a dropped link.

        Raises:
            ContactUnsupportedError: a CB3, or PolyScope before 5.4: no contact detection; nothing moved.
            ValueError: a bad target, speed or acceleration, or the TCP is already at the end pose.
            ReachError, ProtectiveStopError, EmergencyStopError, ArmFault, DeviceTimeoutError,
            DeviceNotConnectedError: as ``move_linear``.
        """
        return self._contact.move_until_contact(T_base_tcp_end, speed_mm_s, accel_mm_s2)

    @property
    def supports_contact(self) -> bool:
        """Whether this controller can end a move on contact (an e-Series on PolyScope 5.4 or later).

        Raises:
            DeviceNotConnectedError: the dashboard cannot be reached to ask.
        """
        return self._contact.supports_contact()

    def stop(self) -> None:
        """Decelerate to rest (stopL) and return once stopped; a no-op if the control script is not running.

        Raises:
            DeviceTimeoutError, DeviceNotConnectedError: the control interface did not answer.
        """
        self._motion.stop()

    def set_teach_mode(self, enabled: bool) -> None:
        """Enter or leave teach mode (the arm can be pushed by hand; moves are refused meanwhile)."""
        self._motion.set_teach_mode(enabled)

    # ----- operator actions --------------------------------------------------------------------------------
    def restart_control_script(self) -> None:
        """Upload ur_rtde's control script again, after someone stopped it (operator's request only).

        ``unlock_protective_stop()`` and ``release_brakes()`` do this themselves.

        Raises:
            ProtectiveStopError, EmergencyStopError, ArmFault: the arm cannot run a program now.
        """
        self._readiness.restart_control_script()

    def power_on(self) -> None:
        """Power the arm on (operator's request only); returns once it is IDLE (brakes still on).

        Raises:
            EmergencyStopError: the e-stop is still pressed.
            DeviceTimeoutError: the arm did not power up in time.
        """
        self._readiness.power_on()

    def release_brakes(self) -> None:
        """Release the brakes (operator's request only); returns once the arm is RUNNING and controllable.

        Raises:
            EmergencyStopError: the e-stop is still pressed.
            DeviceTimeoutError: the arm did not reach RUNNING in time.
        """
        self._readiness.release_brakes()

    def unlock_protective_stop(self) -> None:
        """Clear a protective stop. Call only after the operator has confirmed that the cell is safe.

        Raises:
            ArmFault: the controller refused (for example, within 5 s of the stop); carries its answer.
            DeviceTimeoutError: the safety status did not return to NORMAL in time.
        """
        if self._readiness.unlock_protective_stop():
            self._motion.teach = False  # a protective stop ends teach mode on the controller
            self._readiness.restart_script()
