"""The connection to a UR controller: its three ur_rtde clients, opened, probed, rebuilt and closed.

``DashboardClient`` (29999) for modes and popups, ``RTDEReceiveInterface`` (30004) for the state
stream, and ``RTDEControlInterface`` (30004 inputs + the script uploaded on 30003) for motion; the
last runs in a child process (``drivers.ur_control_process``). A dead host must fail in seconds, not
minutes, so every port is probed with the connect deadline first. A dropped link is rebuilt from
scratch, with bounded retries and exponential back-off, never half-patched.

With ``upper_range_registers`` both RTDE clients use registers 24..47 (ur_rtde's
``FLAG_UPPER_RANGE_REGISTERS``), for a controller whose lower registers a fieldbus adapter
(EtherNet/IP, PROFINET, MODBUS) already holds; ur_rtde otherwise fails with "already in use".
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable
from typing import Any

from drivers.errors import ArmFault, DeviceNotConnectedError, DeviceTimeoutError
from drivers.ur_control_process import (
    FLAG_UPLOAD_SCRIPT,
    FLAG_UPPER_RANGE_REGISTERS,
    ControlProcess,
    ControlProcessError,
)
from drivers.ur_dashboard import URDashboard

log = logging.getLogger(__name__)

DEVICE = "arm"
DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT = 29999, 30004, 30003


class URLink:
    """The clients to one controller at ``host``.

    ``on_connected`` runs after every (re)connect, once the dashboard and the stream are up; the arm
    uses it to decide whether to open motion control. Times are seconds.
    """

    def __init__(
        self,
        host: str,
        *,
        connect_timeout_s: float,
        frequency_hz: float,
        reconnect_attempts: int,
        reconnect_backoff_s: float,
        upper_range_registers: bool,
        on_connected: Callable[[], None],
    ) -> None:
        self.host = host
        self._connect_timeout_s = connect_timeout_s
        self._frequency_hz = frequency_hz
        self._reconnect_attempts = reconnect_attempts
        self._reconnect_backoff_s = reconnect_backoff_s
        self.upper_range_registers = upper_range_registers
        self._on_connected = on_connected
        self.dashboard = URDashboard(host, connect_timeout_s)
        self.receive: Any = None
        self.control: ControlProcess | None = None
        self.lost: str | None = None  # why the link is gone, once reconnecting has given up
        self.reconnects = 0

    @property
    def opened(self) -> bool:
        """Whether ``connect()`` succeeded and ``close()`` has not been called since (the link may be down)."""
        return self.dashboard.connected

    # ----- connecting -----------------------------------------------------------------------------------
    def probe(self, port: int) -> None:
        """Reach ``port`` within the connect deadline, so a dead host fails fast, not after minutes.

        Raises:
            DeviceTimeoutError: no answer within the deadline.
            DeviceNotConnectedError: the host refused or is unreachable.
        """
        try:
            with socket.create_connection((self.host, port), timeout=self._connect_timeout_s):
                pass
        except TimeoutError as exc:
            raise DeviceTimeoutError(DEVICE, f"{self.host}:{port} did not answer within "
                                             f"{self._connect_timeout_s:.1f} s") from exc
        except OSError as exc:
            raise DeviceNotConnectedError(DEVICE, f"cannot reach {self.host}:{port}: {exc}") from exc

    def connect(self) -> None:
        """Probe the ports, connect the dashboard and the stream, then run ``on_connected``.

        Raises:
            DeviceNotConnectedError, DeviceTimeoutError: a port or a client could not be reached.
        """
        import rtde_receive

        for port in (DASHBOARD_PORT, RTDE_PORT, SCRIPT_PORT):
            self.probe(port)
        self.dashboard.connect()
        try:
            self.receive = rtde_receive.RTDEReceiveInterface(self.host, self._frequency_hz, [], False,
                                                             self.upper_range_registers)
        except RuntimeError as exc:
            raise DeviceNotConnectedError(DEVICE, f"RTDE stream from {self.host}: {exc}") from exc
        self._on_connected()

    def open_control(self) -> None:
        """Start the control interface (it uploads ur_rtde's control script).

        Raises:
            DeviceNotConnectedError: the interface could not be started.
        """
        flags = FLAG_UPLOAD_SCRIPT | (FLAG_UPPER_RANGE_REGISTERS if self.upper_range_registers else 0)
        try:
            self.control = ControlProcess(self.host, self._frequency_hz, flags=flags,
                                          start_timeout_s=self._connect_timeout_s + 10.0)
        except ControlProcessError as exc:
            raise DeviceNotConnectedError(DEVICE, f"control interface on {self.host}: {exc}") from exc

    def control_alive(self) -> bool:
        return self.control is not None and self.control.alive()

    def ctl(self, name: str, *args: Any, timeout_s: float = 10.0) -> Any:
        """Call the control interface; a dead or wedged control process is discarded.

        Raises:
            DeviceTimeoutError: no answer within ``timeout_s`` (the process was killed).
            DeviceNotConnectedError: there is no control process, or it died.
            ArmFault: ur_rtde raised inside the call.
        """
        control = self.control
        if control is None:
            raise DeviceNotConnectedError(DEVICE, f"{name}: motion control is not open")
        try:
            return control.call(name, *args, timeout_s=timeout_s)
        except ControlProcessError as exc:
            if exc.remote:
                raise ArmFault(DEVICE, f"{name}: {exc}") from exc
            control.kill()
            self.control = None
            if exc.timeout:
                raise DeviceTimeoutError(DEVICE, f"{name}: {exc}") from exc
            raise DeviceNotConnectedError(DEVICE, f"{name}: {exc}") from exc

    # ----- closing and rebuilding ---------------------------------------------------------------------
    def close(self, polite: bool = True) -> None:
        """Disconnect whatever is open, control first; never raises (each takes ~0.5 s).

        ``polite=False`` kills the control process instead of disconnecting it (the link is gone anyway).
        """
        control, self.control = self.control, None
        if control is not None:
            if polite:
                control.close()
            else:
                control.kill()
        receive, self.receive = self.receive, None
        if receive is not None:
            try:
                receive.disconnect()
            except Exception as exc:  # closing must not mask the original error
                log.warning("closing the RTDE stream of %s failed: %s", self.host, exc)
        self.dashboard.disconnect()

    def rebuild(self) -> None:
        """Throw every client away and connect afresh, with bounded retries.

        Raises:
            DeviceNotConnectedError: the controller could not be reached after every attempt.
        """
        last: Exception | None = None
        for attempt in range(self._reconnect_attempts):
            self.close(polite=False)
            try:
                self.connect()
                self.lost = None
                self.reconnects += 1
                log.warning("reconnected to arm %s (attempt %d)", self.host, attempt + 1)
                return
            except (DeviceNotConnectedError, DeviceTimeoutError, RuntimeError, OSError) as exc:
                last = exc
                time.sleep(self._reconnect_backoff_s * (2**attempt))
        self.close(polite=False)
        self.lost = (f"lost the link to {self.host} and {self._reconnect_attempts} reconnect attempts failed: "
                     f"{last}")
        raise DeviceNotConnectedError(DEVICE, self.lost)
