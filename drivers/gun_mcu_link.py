"""One open serial link to the gun's MCU: lines out, parsed replies in, and the moment it is lost.

Reads never block longer than ``READ_POLL_S`` before the caller's deadline is checked again. A read
or write failure (the adapter unplugged, a wedged USB-UART) closes the port and marks the link lost
for good; the driver opens a new link to recover.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import NoReturn

import serial

from drivers.errors import DeviceNotConnectedError, DeviceProtocolError
from drivers.gun_mcu_protocol import MAX_LINE_BYTES, McuReply, parse_reply
from drivers.serial_port import SERIAL_IO_ERRORS

log = logging.getLogger(__name__)

#: The port's read timeout: the longest a read blocks before the deadline is checked again. Fixed,
#: because changing pyserial's timeout re-runs tcsetattr, which some USB-UART drivers pass to the chip.
READ_POLL_S = 0.01


class McuLink:
    """Lines over the open port ``ser`` (named ``port``, for messages, and belonging to ``device``).

    ``max_noise_lines`` unparseable lines are tolerated per exchange; ``write_timeout_s`` is the port's.
    """

    def __init__(self, ser: serial.SerialBase, *, port: str, device: str, max_noise_lines: int,
                 write_timeout_s: float) -> None:
        self._ser: serial.SerialBase | None = ser
        self.port = port
        self.device = device
        self._max_noise = max_noise_lines
        self._write_timeout_s = write_timeout_s
        self._rx = bytearray()
        self.lost: str | None = None  # why the link failed, once it has

    def close(self) -> None:
        """Close the port; never raises."""
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except SERIAL_IO_ERRORS as exc:
                log.debug("closing %s: %s", self.port, exc)

    def send(self, data: bytes) -> None:
        """Write ``data`` and flush it to the wire.

        Raises:
            DeviceNotConnectedError: the write failed or timed out (the link is lost).
        """
        ser = self._require_open()
        try:
            ser.write(data)
            ser.flush()
        except serial.SerialTimeoutException as exc:
            self._lose(f"write timed out after {self._write_timeout_s:.3g} s ({exc})")
        except SERIAL_IO_ERRORS as exc:
            self._lose(f"write failed: {exc}")

    def await_reply(self, wanted: Callable[[McuReply], bool], deadline: float, what: str) -> McuReply | None:
        """Read lines until one satisfies ``wanted`` (a predicate) or ``deadline`` passes (None).

        Unparseable lines count against ``max_noise_lines``; valid lines that are not wanted (stale
        answers to earlier exchanges, a BOOT banner) are skipped.

        Raises:
            DeviceProtocolError: more than ``max_noise_lines`` unparseable lines.
            DeviceNotConnectedError: a read failed (the link is lost).
        """
        noise = 0
        while True:
            line = self._read_line(deadline)
            if line is None:
                return None
            reply = parse_reply(line)
            if reply is None:
                noise += 1
                log.warning("%s: skipped unparseable line %r while waiting for %s", self.port, line, what)
                if noise > self._max_noise:
                    raise DeviceProtocolError(
                        self.device, f"more than {self._max_noise} unparseable lines from {self.port} "
                        f"while waiting for {what} (last: {line[:MAX_LINE_BYTES]!r}); "
                        "wrong port or baud rate?")
                continue
            if reply.noise:
                log.warning("%s: dropped %d noise bytes before %s", self.port, reply.noise, reply.kind)
            if reply.kind == "BOOT":
                log.warning("%s: the MCU reset (boot %s, fire counter %s)", self.port, reply.boot, reply.fires)
            if wanted(reply):
                return reply
            log.info("%s: skipped stale %s while waiting for %s", self.port, line, what)

    def _read_line(self, deadline: float) -> bytes | None:
        ser = self._require_open()
        while True:
            end = self._rx.find(b"\n")
            if end >= 0:
                line = bytes(self._rx[:end])
                del self._rx[: end + 1]
                return line
            if len(self._rx) > 2 * MAX_LINE_BYTES:
                cut = len(self._rx) - MAX_LINE_BYTES
                line = bytes(self._rx[:cut])
                del self._rx[:cut]
                return line  # an over-long run without a newline is noise; its tail may start a reply
            if deadline - time.monotonic() <= 0:
                return None
            try:  # returns as soon as a byte is there, else after READ_POLL_S
                chunk = ser.read(max(1, ser.in_waiting))
            except SERIAL_IO_ERRORS as exc:
                self._lose(f"read failed: {exc}")
            self._rx += chunk

    def _lose(self, why: str) -> NoReturn:
        self.lost = why
        self.close()
        raise DeviceNotConnectedError(self.device, f"link to {self.port} lost: {why}")

    def _require_open(self) -> serial.SerialBase:
        if self._ser is None:
            raise DeviceNotConnectedError(self.device, f"link to {self.port} was lost earlier ({self.lost})")
        return self._ser
