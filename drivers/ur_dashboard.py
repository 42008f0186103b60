"""The UR dashboard server (port 29999): one text line per command, one answer line each.

The driver uses it for what RTDE cannot do: power on, brake release, unlocking a protective stop and
closing popups. ur_rtde's ``DashboardClient`` raises bare ``RuntimeError`` for every socket problem;
this wrapper turns each into the project's device errors and reconnects once when the link dropped.
"""

from __future__ import annotations

import logging
from typing import Any

from drivers.errors import DeviceNotConnectedError

log = logging.getLogger(__name__)

DEVICE = "arm"


class URDashboard:
    """A dashboard connection to ``host``; ``connect_timeout_s`` bounds each (re)connect."""

    def __init__(self, host: str, connect_timeout_s: float) -> None:
        self.host = host
        self._timeout_ms = int(connect_timeout_s * 1000)
        self._client: Any = None

    @property
    def connected(self) -> bool:
        return self._client is not None

    def connect(self) -> None:
        """Open the connection (the server greets; ur_rtde reads the greeting).

        Raises:
            DeviceNotConnectedError: the server could not be reached or did not accept the connection.
        """
        import dashboard_client

        client = dashboard_client.DashboardClient(self.host)
        self._client = client
        try:
            client.connect(self._timeout_ms)
        except RuntimeError as exc:
            raise DeviceNotConnectedError(DEVICE, f"dashboard on {self.host}: {exc}") from exc
        if not client.isConnected():
            raise DeviceNotConnectedError(DEVICE, f"dashboard on {self.host} did not accept a connection")

    def call(self, command: str) -> str:
        """Send one command line and return the answer, stripped; reconnects once if the link dropped.

        Raises:
            DeviceNotConnectedError: not connected, or the command failed again after a reconnect.
        """
        for attempt in (1, 2):
            client = self._client
            if client is None:
                raise DeviceNotConnectedError(DEVICE, "not connected; use the arm as a context manager")
            try:
                client.send(command + "\n")
                return str(client.receive()).strip()
            except RuntimeError as exc:
                if attempt == 2:
                    raise DeviceNotConnectedError(DEVICE, f"dashboard on {self.host}: {command!r} failed again "
                                                          f"after a reconnect: {exc}") from exc
                log.warning("dashboard on %s dropped (%s); reconnecting once", self.host, exc)
                self._reconnect(client, command, exc)
        raise AssertionError("unreachable")

    def _reconnect(self, client: Any, command: str, why: RuntimeError) -> None:
        """Reconnect ``client``; it stays the client, so a later call tries again once the server is back."""
        try:
            client.disconnect()
            client.connect(self._timeout_ms)
        except RuntimeError as exc:  # ur_rtde raises bare RuntimeErrors ("End of file", "Connection refused")
            raise DeviceNotConnectedError(DEVICE, f"dashboard on {self.host} dropped during {command!r} ({why}) "
                                                  f"and the reconnect failed: {exc}") from exc
        if not client.isConnected():
            raise DeviceNotConnectedError(DEVICE, f"dashboard on {self.host} dropped during {command!r} ({why}) "
                                                  "and did not accept a reconnect")

    def disconnect(self) -> None:
        """Close the connection; never raises (closing must not mask the error that led here)."""
        client, self._client = self._client, None
        if client is None:
            return
        try:
            client.disconnect()
        except Exception as exc:
            log.warning("closing the dashboard of %s failed: %s", self.host, exc)
