"""Whether the arm may move, and the operator's actions that make it so.

Before every motion the driver checks the robot mode, the safety mode and that ur_rtde's control
script runs; it never fixes any of these behind the operator's back. Powering on, releasing the
brakes, unlocking a protective stop and restarting a stopped script each happen only when the
operator asks (``power_on()``, ``release_brakes()``, ``unlock_protective_stop()``,
``restart_control_script()`` on ``URArm``), and each waits, with a deadline, until the controller
shows the result on the state stream.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from drivers.errors import ArmFault, DeviceTimeoutError
from drivers.ur_checks import blocks_motion, state_error
from drivers.ur_codes import MOTION_SAFETY_MODES, RobotMode, RuntimeState
from drivers.ur_link import URLink
from drivers.ur_stream import StateStream

DEVICE = "arm"


class Readiness:
    """Checks and operator actions over ``link`` and ``stream``.

    ``open_control`` starts motion control (and restores the TCP offset); ``after_restart`` runs once a
    re-uploaded script runs (the TCP offset must be set again). ``mode_timeout_s`` bounds each wait.
    """

    def __init__(self, link: URLink, stream: StateStream, *, open_control: Callable[[], None],
                 after_restart: Callable[[], None], mode_timeout_s: float) -> None:
        self._link = link
        self._stream = stream
        self._open_control = open_control
        self._after_restart = after_restart
        self._mode_timeout_s = mode_timeout_s

    def raise_for_state(self, action: str) -> None:
        """Raise the error that explains why ``action`` cannot run or did not succeed."""
        raise state_error(self._stream.sample(fresh=True), action)

    def ready_control(self, action: str) -> None:
        """Make sure the arm may move now and the control script runs; raises the reason if not.

        Raises:
            ProtectiveStopError, EmergencyStopError, ArmFault: the state forbids motion, or the script
                was stopped (``code="SCRIPT_STOPPED"``).
            DeviceTimeoutError, DeviceNotConnectedError: the controller cannot be reached.
        """
        receive = self._stream.sample(fresh=True)
        if blocks_motion(receive):
            raise state_error(receive, action)
        link = self._link
        if not link.control_alive():
            self._open_control()
        elif not link.ctl("isConnected"):
            link.rebuild()
            if link.control is None:
                self._open_control()
        if (int(self._stream.sample().getRuntimeState()) != RuntimeState.PLAYING
                or not link.ctl("isProgramRunning")):
            raise ArmFault(DEVICE, f"{action}: the control script is not running (stopped from the pendant or "
                                   "the dashboard?); call restart_control_script() once the operator agrees",
                           code="SCRIPT_STOPPED")

    def restart_control_script(self) -> None:
        """Upload ur_rtde's control script again, after someone stopped it (operator's request only).

        Raises:
            ProtectiveStopError, EmergencyStopError, ArmFault: the arm cannot run a program now.
        """
        receive = self._stream.sample(fresh=True)
        if (receive.isEmergencyStopped() or receive.isProtectiveStopped()
                or int(receive.getRobotMode()) != RobotMode.RUNNING):
            self.raise_for_state("restart the control script")
        self.restart_script()

    def restart_script(self) -> None:
        """Re-upload the control script and wait until it runs (opens control first if needed).

        Raises:
            ArmFault: the script did not start within ``mode_timeout_s``.
        """
        link = self._link
        if not link.control_alive():
            self._open_control()
            return
        link.ctl("reuploadScript", timeout_s=self._mode_timeout_s)
        deadline = time.monotonic() + self._mode_timeout_s
        while not link.ctl("isProgramRunning"):
            if time.monotonic() > deadline:
                raise ArmFault(DEVICE, "the control script did not start after re-uploading it")
            time.sleep(0.01)
        self._after_restart()

    def wait_for(self, what: str, done: Callable[[], bool]) -> None:
        """Poll ``done`` until it holds; an e-stop meanwhile raises at once.

        Raises:
            EmergencyStopError: the e-stop is pressed.
            DeviceTimeoutError: ``done`` did not hold within ``mode_timeout_s``.
        """
        deadline = time.monotonic() + self._mode_timeout_s
        while not done():
            if self._stream.sample(fresh=True).isEmergencyStopped():
                self.raise_for_state(what)
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(DEVICE, f"{what} did not complete within {self._mode_timeout_s:.0f} s")
            time.sleep(0.01)

    # ----- operator actions --------------------------------------------------------------------------------
    def power_on(self) -> None:
        """Power the arm on; returns once it is IDLE (brakes still on). See ``URArm.power_on``."""
        stream = self._stream
        if stream.robot_mode(fresh=True) in (RobotMode.IDLE, RobotMode.RUNNING):
            return
        self._link.dashboard.call("power on")
        self.wait_for("power on", lambda: stream.robot_mode() in (RobotMode.IDLE, RobotMode.RUNNING))

    def release_brakes(self) -> None:
        """Release the brakes; returns once RUNNING with the script running. See ``URArm.release_brakes``."""
        stream, link = self._stream, self._link
        if stream.robot_mode(fresh=True) != RobotMode.RUNNING:
            link.dashboard.call("brake release")
            self.wait_for("brake release", lambda: stream.robot_mode() == RobotMode.RUNNING)
        link.dashboard.call("close safety popup")
        if not link.control_alive() or not link.ctl("isProgramRunning"):
            self.restart_script()

    def unlock_protective_stop(self) -> bool:
        """Clear a protective stop; returns whether there was one (the caller then restarts the script).

        See ``URArm.unlock_protective_stop``.
        """
        stream, link = self._stream, self._link
        if not stream.sample(fresh=True).isProtectiveStopped():
            return False
        reply = link.dashboard.call("unlock protective stop")
        if reply != "Protective stop releasing":
            raise ArmFault(DEVICE, f"the controller refused to unlock the protective stop: {reply}",
                           code="UNLOCK_REFUSED")
        link.dashboard.call("close safety popup")
        self.wait_for("unlock", lambda: stream.safety_mode() in MOTION_SAFETY_MODES)
        return True
