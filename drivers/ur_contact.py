"""Touch-off on a UR: a straight move that ends where the tool meets something (``ContactSensingArm``).

How: ur_rtde's contact detection (``startContactDetection``) runs a thread in its control script that
watches URScript's ``tool_contact``; on a contact it stops the move under way (``stopl(3)``) and moves
back to the joint position at which the contact began. So the driver arms it, starts an ordinary
asynchronous ``moveL`` to the end pose, watches the stream until the arm has settled, and then asks
``stopContactDetection`` (which also disarms) whether a contact ended the move.

Why not ``moveUntilContact``: it runs ``speedl`` until a contact, with no end pose, and blocks the
client for up to 300 s; an arm that misses the bar would carry on until a limit stops it. The
``moveL`` bounds the travel: no contact means the arm rests at the end pose.

Why wait for a settled arm before asking: the script handles the contact in its main loop (stop,
then the ``movel`` back), and a command sent meanwhile is answered with a stale result. Settled is
``SETTLED_SAMPLES`` consecutive fresh samples at a standstill (the zero-speed instant between the
brake and the move back lasts one sample at most).

``tool_contact`` exists from PolyScope 5.4 on (ur_rtde drops those script lines for older versions,
and the commands then do nothing and report success). So a CB3, or an e-Series before 5.4, is refused
with ``ContactUnsupportedError`` before anything moves.
"""

from __future__ import annotations

import logging
import re
import time

import numpy as np
from numpy.typing import NDArray

from drivers.errors import ArmFault, DeviceNotConnectedError, DeviceTimeoutError
from drivers.ports import Contact
from drivers.ur_checks import blocks_motion, check_motion_limits, is_steady, segment_time
from drivers.ur_codes import RuntimeState
from drivers.ur_link import URLink
from drivers.ur_motion import MotionSupervisor
from drivers.ur_readiness import Readiness
from drivers.ur_stream import POLL_S, StateStream
from drivers.ur_units import mm_to_m, pose_from_ur, pose_to_ur

log = logging.getLogger(__name__)

DEVICE = "arm"
CONTACT_MIN_VERSION = (5, 4)
SETTLED_SAMPLES = 3
#: Before the arm is first seen moving, a standstill counts as settled only after this long (s): the
#: first samples after the start may predate the motion.
START_GRACE_S = 0.5


class ContactUnsupportedError(ArmFault):
    """The controller has no contact detection (a CB3, or PolyScope before 5.4): touch-off is impossible."""


def parse_polyscope_version(answer: str) -> tuple[int, int, int] | None:
    """``(major, minor, bugfix)`` from the dashboard's ``PolyscopeVersion`` answer, None if unreadable."""
    match = re.search(r"(\d+)\.(\d+)\.(\d+)", answer)
    if match is None:
        return None
    major, minor, bugfix = (int(g) for g in match.groups())
    return major, minor, bugfix


class ContactMover:
    """Runs contact moves for ``URArm`` over its link, stream, readiness and motion supervisor."""

    def __init__(self, link: URLink, stream: StateStream, readiness: Readiness, motion: MotionSupervisor) -> None:
        self._link = link
        self._stream = stream
        self._readiness = readiness
        self._motion = motion
        self._version: tuple[int, int, int] | None = None

    def polyscope_version(self) -> tuple[int, int, int]:
        """The controller's PolyScope version (asked once per driver).

        Raises:
            ArmFault: the dashboard's answer names no version.
            DeviceNotConnectedError: the dashboard cannot be reached.
        """
        if self._version is None:
            answer = self._link.dashboard.call("PolyscopeVersion")
            version = parse_polyscope_version(answer)
            if version is None:
                raise ArmFault(DEVICE, f"the dashboard's PolyscopeVersion answer names no version: {answer!r}")
            self._version = version
        return self._version

    def supports_contact(self) -> bool:
        """Whether the controller can end a move on contact (PolyScope 5.4 or later)."""
        return self.polyscope_version()[:2] >= CONTACT_MIN_VERSION

    def move_until_contact(self, T_base_tcp_end: NDArray[np.float64], speed_mm_s: float,
                           accel_mm_s2: float) -> Contact:
        """Move the TCP straight towards ``T_base_tcp_end`` (4x4, mm) at mm/s and mm/s²; stop on contact.

        Raises:
            ContactUnsupportedError: the controller has no contact detection (nothing moved).
            ValueError: a bad target, speed or acceleration, or a target where the TCP already is.
            ReachError, ProtectiveStopError, EmergencyStopError, ArmFault, DeviceTimeoutError,
            DeviceNotConnectedError: as ``move_linear``; also when the arm stops short without a contact.
        """
        action = "move_until_contact"
        version = self.polyscope_version()
        if version[:2] < CONTACT_MIN_VERSION:
            raise ContactUnsupportedError(
                DEVICE, f"{action}: PolyScope {'.'.join(map(str, version))} has no contact detection (tool_contact "
                        "needs an e-Series on 5.4 or later); touch off with another method", code="NO_CONTACT")
        check_motion_limits(speed_mm_s, accel_mm_s2, 0.0)
        target = pose_to_ur(T_base_tcp_end)
        self._motion.check_targets([T_base_tcp_end])
        if self._motion.teach:
            raise ArmFault(DEVICE, f"{action}: the arm is in teach mode; leave it first")
        self._readiness.ready_control(action)
        start = pose_from_ur(self._stream.sample().getActualTCPPose())
        travel = np.asarray(T_base_tcp_end, dtype=float)[:3, 3] - start[:3, 3]
        distance = float(np.linalg.norm(travel))
        if distance < 1e-6:
            raise ValueError(f"{action}: the end pose is where the TCP already is; give it a direction")
        direction = [*(travel / distance).tolist(), 0.0, 0.0, 0.0]  # base frame: contacts along the move
        if not self._link.ctl("startContactDetection", direction):
            self._readiness.raise_for_state(action)
        try:
            if not self._link.ctl("moveL", target, mm_to_m(speed_mm_s), mm_to_m(accel_mm_s2), True):
                self._readiness.raise_for_state(action)
            estimate = segment_time(start, T_base_tcp_end, speed_mm_s, accel_mm_s2)
            arrived = self._watch(action, T_base_tcp_end, estimate)
            touched = bool(self._link.ctl("stopContactDetection"))
        except BaseException:
            self._stop_detection_best_effort()
            raise
        T_rest = pose_from_ur(self._stream.sample(fresh=True).getActualTCPPose())
        if not touched and not arrived:
            short_mm = float(np.linalg.norm(T_rest[:3, 3] - T_base_tcp_end[:3, 3]))
            raise ArmFault(DEVICE, f"{action}: the arm stopped {short_mm:.2f} mm short of the end without "
                                   "reporting a contact")
        return Contact(touched=touched, T_base_tcp=T_rest)

    def _watch(self, action: str, T_end: NDArray[np.float64], estimate_s: float) -> bool:
        """Wait until the arm has settled, at the end pose or anywhere else (a contact); True if at the end.

        Raises:
            ProtectiveStopError, EmergencyStopError, ArmFault: the arm stopped otherwise, or the script did.
            DeviceTimeoutError: the stream stalled, or no standstill within twice the estimate plus 10 s.
        """
        allowed_s = 2.0 * estimate_s + 10.0
        started = time.monotonic()
        deadline = started + allowed_s
        moved = False
        still = 0
        first = True
        last_ts: float | None = None
        while True:
            try:
                receive = self._stream.sample(fresh=first)  # the first must postdate the moveL
                first = False
            except DeviceTimeoutError:
                self._motion.stop_best_effort()
                raise
            ts = float(receive.getTimestamp())
            if ts == last_ts:  # count each sample once
                time.sleep(POLL_S)
                continue
            last_ts = ts
            if blocks_motion(receive):
                self._readiness.raise_for_state(action)
            if int(receive.getRuntimeState()) != RuntimeState.PLAYING:
                raise ArmFault(DEVICE, f"{action}: the control script stopped during the move "
                                       "(stopped from the pendant or dashboard?)")
            if is_steady(receive.getActualTCPSpeed()):
                still += 1
            else:
                moved, still = True, 0
            at_end = self._motion.at(pose_from_ur(receive.getActualTCPPose()), T_end)
            settled = still >= SETTLED_SAMPLES and (moved or at_end or time.monotonic() - started > START_GRACE_S)
            if settled:
                return at_end
            if time.monotonic() > deadline:
                self._motion.stop_best_effort()
                raise DeviceTimeoutError(DEVICE, f"{action}: the arm did not come to rest within {allowed_s:.0f} s")
            time.sleep(POLL_S)

    def _stop_detection_best_effort(self) -> None:
        try:
            if self._link.control_alive():
                self._link.ctl("stopContactDetection", timeout_s=0.5)
        except (DeviceTimeoutError, DeviceNotConnectedError, ArmFault) as exc:
            log.warning("could not stop contact detection on arm %s: %s", self._link.host, exc)
