"""The tying gun wired to an LCUS-1 USB relay (CH340, 9600 8N1): the cheapest trigger, and the bluntest.

Frames are four bytes, ``A0 <channel> <op> <sum>`` with ``sum = (0xA0 + channel + op) & 0xFF``:
ON for channel 1 is ``A0 01 01 A2``, OFF is ``A0 01 00 A1``. The board never replies, so:

- **it cannot confirm a tie.** ``tie()`` returning ``ok=True`` means the trigger pulse was sent, not
  that wire went round the bars; jams and an empty spool go unseen. Check ties by vision, or use the
  MCU dialect (drivers/gun_mcu.py) where that matters.
- **it latches.** If the host dies between ON and OFF the gun's trigger stays closed. So this driver
  sends OFF at start-up, in a ``finally`` around every pulse (also when an exception or Ctrl-C
  interrupts it), and at exit. The pulse length is timed by the host, so a hung host process can
  still leave it ON: fit the gun with its own cycle limit if you can.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Self

import serial

from drivers.connection import released_on_failure
from drivers.errors import DeviceNotConnectedError
from drivers.ports import GunHealth, TieResult
from drivers.serial_port import SERIAL_IO_ERRORS, open_serial

log = logging.getLogger(__name__)

START = 0xA0


def relay_frame(channel: int, on: bool) -> bytes:
    """The four-byte LCUS command switching ``channel`` (1..255) on or off."""
    if not 1 <= channel <= 0xFF:
        raise ValueError(f"relay channel must be 1..255, got {channel}")
    op = 1 if on else 0
    return bytes([START, channel, op, (START + channel + op) & 0xFF])


class RelayGun:
    """A tying gun whose trigger is an LCUS-1 relay contact. Implements ``GunPort``.

    ``pulse_s`` is how long the trigger is held closed per tie (seconds); ``settle_s`` the pause after
    each OFF, so contacts and the gun's own logic settle before the next command. ``sleep`` is the
    delay function (injectable so a test can interrupt a pulse).
    """

    def __init__(
        self,
        port: str,
        *,
        channel: int = 1,
        pulse_s: float = 0.35,
        settle_s: float = 0.05,
        baudrate: int = 9600,
        write_timeout_s: float = 0.5,
        sleep: Callable[[float], None] = time.sleep,
        device: str = "gun",
    ) -> None:
        if not 0 < pulse_s <= 2.0:
            raise ValueError(f"pulse_s must be in (0, 2] s, got {pulse_s}")
        if settle_s < 0:
            raise ValueError(f"settle_s must be >= 0, got {settle_s}")
        self.port = port
        self.device = device
        self._on = relay_frame(channel, True)
        self._off = relay_frame(channel, False)
        self._pulse_s = pulse_s
        self._settle_s = settle_s
        self._baudrate = baudrate
        self._write_timeout_s = write_timeout_s
        self._sleep = sleep
        self._ser: serial.SerialBase | None = None
        self._lock = threading.Lock()

    def __enter__(self) -> Self:
        """Open the port and switch the relay OFF (whatever state a previous run left it in).

        Raises:
            DeviceNotFoundError: no such port.
            DeviceNotConnectedError: the port cannot be opened, or the OFF frame cannot be written.
        """
        self._ser = open_serial(self.port, device=self.device, baudrate=self._baudrate,
                                timeout_s=0.0, write_timeout_s=self._write_timeout_s)
        with released_on_failure(self._close):
            self._write(self._off, "switching the relay OFF at start-up")
            self._sleep(self._settle_s)
        return self

    def __exit__(self, *exc: object) -> None:
        """Switch OFF and close. An OFF failure raises unless another exception is already leaving."""
        try:
            if self._ser is not None:
                self._write(self._off, "switching the relay OFF at exit")
        except DeviceNotConnectedError:
            if exc and exc[0] is None:
                raise
            log.exception("%s: could not switch the relay OFF at exit", self.port)
        finally:
            self._close()

    def tie(self) -> TieResult:
        """Close the trigger for ``pulse_s``, then open it, always.

        Returns ``ok=True`` with the pulse width sent: the relay cannot confirm the tie itself.

        Raises:
            DeviceNotConnectedError: not open, or a write failed (if the OFF write failed, the message
                says the relay may be latched ON).
        """
        with self._lock:
            if self._ser is None:
                raise DeviceNotConnectedError(self.device, f"{self.port} is not open; use the gun as a context manager")
            on_at = time.monotonic()
            try:
                self._write(self._on, "switching the relay ON")
                on_at = time.monotonic()
                self._sleep(self._pulse_s)
            finally:
                self._write(self._off, "switching the relay OFF after a pulse")
            off_at = time.monotonic()
            self._sleep(self._settle_s)
            return TieResult(ok=True, duration_s=off_at - on_at)

    def health(self) -> GunHealth:
        """Re-send OFF (harmless, idempotent): ready when the port still takes it.

        The relay cannot report the gun's state, so ``ready`` only speaks for the USB link.

        Raises:
            DeviceNotConnectedError: the gun was never opened, or was closed.
        """
        with self._lock:
            if self._ser is None:
                raise DeviceNotConnectedError(self.device, f"{self.port} is not open")
            try:
                self._write(self._off, "health check")
            except DeviceNotConnectedError as exc:
                return GunHealth(ready=False, detail=exc.message)
            return GunHealth(ready=True, detail="relay port writable; the relay cannot report the gun's state")

    def _write(self, frame: bytes, what: str) -> None:
        ser = self._ser
        if ser is None:
            raise DeviceNotConnectedError(self.device, f"{what}: {self.port} is not open")
        try:
            written = ser.write(frame)
            ser.flush()
        except SERIAL_IO_ERRORS as exc:
            raise DeviceNotConnectedError(self.device, self._failure(frame, what, str(exc))) from exc
        if written != len(frame):
            raise DeviceNotConnectedError(self.device, self._failure(frame, what, f"wrote {written}/4 bytes"))

    def _failure(self, frame: bytes, what: str, why: str) -> str:
        danger = " THE RELAY MAY BE LATCHED ON: cut the gun's power." if frame == self._off else ""
        return f"{what} on {self.port} failed ({why}).{danger}"

    def _close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except SERIAL_IO_ERRORS as exc:
                log.debug("closing %s: %s", self.port, exc)
