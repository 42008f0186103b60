"""The RTDE state stream as the driver reads it: only recent samples, a stall noticed, a drop rebuilt.

ur_rtde's receive interface keeps the last sample it got and answers every getter from it, however
old, so a stalled stream looks like a frozen arm. ``StateStream`` watches the sample timestamp: the
stream counts as alive while that timestamp keeps changing, and as stalled once it has not changed
for ``stale_after_s`` seconds. A receive interface that reports itself disconnected is rebuilt
through the link (all clients, from scratch).
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

from drivers.errors import DeviceNotConnectedError, DeviceTimeoutError
from drivers.ur_link import URLink

log = logging.getLogger(__name__)

DEVICE = "arm"
POLL_S = 0.004  # well under one 125 Hz period


class StateStream:
    """Fresh samples from the receive interface of ``link``; ``stale_after_s`` in seconds."""

    def __init__(self, link: URLink, stale_after_s: float) -> None:
        self._link = link
        self._stale_after_s = stale_after_s
        self._last_ts = math.nan
        self._last_ts_wall = 0.0
        self._last_poll_wall = 0.0

    def reset(self) -> None:
        """Forget the last timestamp (a new connection's first sample is new whatever its value)."""
        self._last_ts = math.nan

    def sample(self, fresh: bool = False) -> Any:
        """The receive interface with recent data; rebuilds a dropped link.

        "Recent": the stream's timestamp was seen to change within the last ``stale_after_s``, so data
        is at most about twice that old. With ``fresh``, waits for a sample taken after this call began
        (needed right after a command or a fault, when the last sample may predate its effect); that
        costs up to two stream periods.

        Raises:
            DeviceTimeoutError: the stream is connected but has stopped delivering.
            DeviceNotConnectedError: not connected, or the link could not be restored.
        """
        link = self._link
        if link.receive is None:
            if not link.opened:
                raise DeviceNotConnectedError(DEVICE, link.lost or "not connected; use the arm as a context manager")
            link.rebuild()
        start = time.monotonic()
        # If we were watching the stream a moment ago, "unchanged since _last_ts_wall" is a measured
        # silence; otherwise give the stream a full stale_after_s from now to show a new sample.
        silent_since = self._last_ts_wall if start - self._last_poll_wall < 0.1 else start
        # Two new samples guarantee one generated after this call began (the first may have been in flight).
        needed = 2 if fresh else 0
        seen = link.receive.getTimestamp()
        while True:
            receive = link.receive
            if not receive.isConnected():
                log.warning("RTDE stream from %s dropped", link.host)
                link.rebuild()
                receive, needed = link.receive, 0  # a new connection's samples are all new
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
                raise DeviceTimeoutError(DEVICE, f"no RTDE data from {link.host} for "
                                                 f"{now - self._last_ts_wall:.1f} s")
            time.sleep(POLL_S)

    def robot_mode(self, fresh: bool = False) -> int:
        """RTDE ``robot_mode`` (see ``drivers.ur_codes.RobotMode``)."""
        return int(self.sample(fresh).getRobotMode())

    def safety_mode(self) -> int:
        """RTDE ``safety_mode`` (see ``drivers.ur_codes.SafetyMode``)."""
        return int(self.sample().getSafetyMode())
