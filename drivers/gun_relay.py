"""The tying gun wired to an LCUS-1 USB relay (CH340, 9600 8N1): the cheapest trigger, and the bluntest.

Frames are four bytes, ``A0 <channel> <op> <sum>`` with ``sum = (0xA0 + channel + op) & 0xFF``:
ON for channel 1 is ``A0 01 01 A2``, OFF is ``A0 01 00 A1``. The board never replies, so:

- **it cannot confirm a tie.** ``tie()`` returning ``ok=True`` means the trigger pulse was sent, not
  that wire went round the bars; jams and an empty spool go unseen. Check ties by vision, or use the
  MCU dialect (drivers/gun_mcu.py) where that matters.
- **it latches.** If the host stops between ON and OFF the gun's trigger stays closed. So the OFF goes
  out at start-up, in a ``finally`` around every pulse, and at exit; SIGTERM and SIGHUP during a pulse
  switch it off at once (``emergency_off()`` does the same for the cell's own handlers); and a guard
  process (``drivers.relay_guard``) switches it off when the pulse overruns its deadline or this
  process dies, SIGKILL included. docs/gun-mcu-protocol.md says what still needs a hardware timer.

A port that vanished (USB unplug) is re-opened on the next call, a bounded number of times; a lost
OFF after a pulse is retried through a re-open before the driver gives up and says the relay may be
latched ON.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType, TracebackType
from typing import Any, Self

import serial

from drivers.errors import DeviceError, DeviceNotConnectedError, GunFault, RelayPulseInterruptedError
from drivers.ports import GunHealth, TieResult
from drivers.relay_guard import PulseGuard, PulseGuardError
from drivers.serial_port import SERIAL_IO_ERRORS, open_serial, reopen

log = logging.getLogger(__name__)

START = 0xA0
#: Signals that end a process politely and that a pulse in progress must survive with the relay OFF.
PULSE_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


def relay_frame(channel: int, on: bool) -> bytes:
    """The four-byte LCUS command switching ``channel`` (1..255) on or off."""
    if not 1 <= channel <= 0xFF:
        raise ValueError(f"relay channel must be 1..255, got {channel}")
    op = 1 if on else 0
    return bytes([START, channel, op, (START + channel + op) & 0xFF])


class _PulseSignal(BaseException):
    """Internal: a SIGTERM/SIGHUP arrived while the trigger was closed (ends the pulse's sleep)."""


class RelayGun:
    """A tying gun whose trigger is an LCUS-1 relay contact. Implements ``GunPort``.

    ``pulse_s`` is how long the trigger is held closed per tie (seconds); ``settle_s`` the pause after
    each OFF, so contacts and the gun's own logic settle before the next command. ``guard`` starts the
    guard process at connect (it needs a local serial device, not a pyserial URL); it cuts a pulse
    ``guard_margin_s`` after its planned end. ``reopen_attempts`` and ``reopen_interval_s`` bound
    re-opening a vanished port. ``sleep`` is the delay function (injectable so a test can interrupt a
    pulse).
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
        guard: bool = True,
        guard_margin_s: float = 0.25,
        reopen_attempts: int = 5,
        reopen_interval_s: float = 0.5,
        sleep: Callable[[float], None] = time.sleep,
        device: str = "gun",
    ) -> None:
        if not 0 < pulse_s <= 2.0:
            raise ValueError(f"pulse_s must be in (0, 2] s, got {pulse_s}")
        if settle_s < 0 or guard_margin_s <= 0:
            raise ValueError(f"settle_s must be >= 0 and guard_margin_s > 0, got {settle_s}, {guard_margin_s}")
        if reopen_attempts < 1 or reopen_interval_s < 0:
            raise ValueError("reopen_attempts must be >= 1 and reopen_interval_s >= 0")
        self.port = port
        self.device = device
        self._on = relay_frame(channel, True)
        self._off = relay_frame(channel, False)
        self._pulse_s = pulse_s
        self._settle_s = settle_s
        self._baudrate = baudrate
        self._write_timeout_s = write_timeout_s
        self._use_guard = guard
        self._guard_margin_s = guard_margin_s
        self._reopen_attempts = reopen_attempts
        self._reopen_interval_s = reopen_interval_s
        self._sleep = sleep
        self._ser: serial.SerialBase | None = None
        self._guard: PulseGuard | None = None
        self._opened = False
        self._lost: str | None = None
        self._pulse_on = False  # the trigger is closed (set between ON and the start of the OFF)
        self._pulses = 0
        self._lock = threading.Lock()

    # ---- connection -------------------------------------------------------------------------

    def __enter__(self) -> Self:
        """Open the port, switch the relay OFF (whatever state a previous run left it in), start the guard.

        Raises:
            DeviceNotFoundError: no such port.
            DeviceNotConnectedError: the port cannot be opened, the OFF frame cannot be written, or the
                guard process did not start.
            ValueError: ``guard`` was asked for a port without a file descriptor (a pyserial URL).
        """
        self._connect()
        self._opened = True
        return self

    def __exit__(self, *exc: object) -> None:
        """Switch OFF and close. An OFF failure raises unless another exception is already leaving."""
        self._opened = False
        if self._ser is None and self._lost is None:
            return  # never opened, or closed already
        try:
            if self._ser is None and self._lost is not None:
                try:
                    self._connect()  # one attempt to get the OFF out through a port that came back
                except DeviceError as err:
                    raise DeviceNotConnectedError(self.device, self._failure(
                        self._off, "switching the relay OFF at exit", err.message)) from err
            self._write(self._off, "switching the relay OFF at exit")
        except DeviceError:
            if exc and exc[0] is None:
                raise
            log.exception("%s: could not switch the relay OFF at exit", self.port)
        finally:
            self._close()
            self._lost = None

    def _connect(self) -> None:
        ser = open_serial(self.port, device=self.device, baudrate=self._baudrate, timeout_s=0.0,
                          write_timeout_s=self._write_timeout_s)
        self._ser, self._lost = ser, None
        try:
            self._write(self._off, "switching the relay OFF at start-up")
            self._sleep(self._settle_s)
            if self._use_guard:
                self._guard = PulseGuard(self._port_fd(ser), self._off)
        except PulseGuardError as exc:
            self._close()
            raise DeviceNotConnectedError(self.device, f"the relay's pulse guard did not start: {exc}") from exc
        except BaseException:
            self._close()
            raise

    def _port_fd(self, ser: serial.SerialBase) -> int:
        try:
            return int(ser.fileno())
        except (AttributeError, OSError, ValueError) as exc:
            raise ValueError(f"the pulse guard needs a local serial device with a file descriptor, not "
                             f"{self.port!r}; pass guard=False to run without it") from exc

    def _close(self) -> None:
        guard, self._guard = self._guard, None
        if guard is not None:
            guard.close()
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except SERIAL_IO_ERRORS as exc:
                log.debug("closing %s: %s", self.port, exc)

    def _ensure_open(self) -> None:
        if self._ser is not None:
            return
        if not self._opened:
            raise DeviceNotConnectedError(self.device, f"{self.port} is not open; use the gun as a context manager")
        reopen(self._connect, port=self.port, device=self.device, why=self._lost or "closed",
               attempts=self._reopen_attempts, interval_s=self._reopen_interval_s)

    # ---- GunPort ----------------------------------------------------------------------------

    def tie(self) -> TieResult:
        """Close the trigger for ``pulse_s``, then open it, always.

        Returns ``ok=True`` with the pulse width sent: the relay cannot confirm the tie itself.

        Raises:
            DeviceNotConnectedError: not open and cannot be (re-)opened, a write failed, or the guard is
                gone (if the OFF could not be sent, the message says the relay may be latched ON).
            RelayPulseInterruptedError: SIGTERM or SIGHUP cut the pulse short (the relay is OFF).
        """
        with self._lock:
            self._ensure_open()
            self._pulses += 1
            with _PulseSignals(self) as signals:
                on_at = time.monotonic()
                try:
                    if self._guard is not None:
                        self._arm_guard()
                    signals.check_before_on()
                    self._write(self._on, "switching the relay ON")
                    self._pulse_on = True
                    signals.on_sent = True
                    on_at = time.monotonic()
                    self._sleep(self._pulse_s)
                finally:
                    self._pulse_on = False
                    self._off_after_pulse()
            off_at = time.monotonic()
            self._sleep(self._settle_s)
            return TieResult(ok=True, duration_s=off_at - on_at)

    def health(self) -> GunHealth:
        """Re-send OFF (harmless, idempotent): ready when the port still takes it (re-opened if it had vanished).

        The relay cannot report the gun's state, so ``ready`` only speaks for the USB link.

        Raises:
            DeviceNotConnectedError: the gun was never opened, or was closed.
        """
        with self._lock:
            if not self._opened:
                raise DeviceNotConnectedError(self.device, f"{self.port} is not open")
            try:
                self._ensure_open()
                self._write(self._off, "health check")
            except DeviceNotConnectedError as exc:
                return GunHealth(ready=False, detail=exc.message)
            return GunHealth(ready=True, detail="relay port writable; the relay cannot report the gun's state")

    def emergency_off(self) -> None:
        """Send OFF now, from any thread or a signal handler: no lock, no waiting, never raises.

        The cell's handlers for SIGTERM, SIGHUP and SIGINT call this before anything else.
        """
        ser = self._ser
        if ser is None:
            return
        try:
            os.write(ser.fileno(), self._off)
        except (AttributeError, OSError, ValueError):
            try:
                ser.write(self._off)
            except Exception as exc:  # an emergency path: log, never raise
                log.error("%s: emergency OFF failed: %s", self.port, exc)

    # ---- the pulse ----------------------------------------------------------------------------

    def _arm_guard(self) -> None:
        assert self._guard is not None
        try:
            self._guard.arm(self._pulse_s + self._guard_margin_s)
        except PulseGuardError as exc:
            self._link_lost(f"the pulse guard stopped: {exc}")
            raise DeviceNotConnectedError(self.device, f"no pulse sent: the relay's pulse guard stopped ({exc}); "
                                                       "it is restarted with the port on the next call") from exc

    def _off_after_pulse(self) -> None:
        """OFF after a pulse; if the port failed, re-open it (which sends OFF) before declaring a latch."""
        try:
            self._write(self._off, "switching the relay OFF after a pulse")
        except DeviceNotConnectedError as exc:
            self._link_lost(exc.message)
            try:
                reopen(self._connect, port=self.port, device=self.device, why=exc.message,
                       attempts=self._reopen_attempts, interval_s=self._reopen_interval_s)
            except DeviceNotConnectedError as again:
                raise DeviceNotConnectedError(self.device, f"{exc.message} {again.message}") from exc
            log.warning("%s: the OFF after a pulse went out only after re-opening the port; the pulse was "
                        "longer than %.3g s", self.port, self._pulse_s)
            return
        guard = self._guard
        if guard is not None and guard.disarm():
            log.warning("%s: the pulse guard cut the pulse at its deadline (%.3g s): this process was late",
                        self.port, self._pulse_s + self._guard_margin_s)

    def _write(self, frame: bytes, what: str) -> None:
        ser = self._ser
        if ser is None:
            raise DeviceNotConnectedError(self.device, self._failure(frame, what, f"{self.port} is not open"))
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

    def _link_lost(self, why: str) -> None:
        self._lost = why
        self._close()


class _PulseSignals:
    """SIGTERM and SIGHUP handlers for the length of one pulse (main thread only; others keep theirs).

    A signal switches the relay OFF at once and ends the pulse; once the pulse's ``finally`` has run,
    it goes to the handler that was installed before (or its default action, which ends the process).
    If that handler returns, the tie raises ``RelayPulseInterruptedError``.
    """

    def __init__(self, gun: RelayGun) -> None:
        self._gun = gun
        self._previous: dict[int, Any] = {}
        self.pending: list[int] = []
        self.on_sent = False

    def __enter__(self) -> Self:
        if threading.current_thread() is threading.main_thread():
            for signum in PULSE_SIGNALS:
                previous = signal.getsignal(signum)
                if previous is signal.SIG_IGN:
                    continue  # this process ignores it: so does its pulse
                self._previous[signum] = previous
                signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self._gun.emergency_off()
        self.pending.append(signum)
        if self._gun._pulse_on:
            raise _PulseSignal(signum)

    def check_before_on(self) -> None:
        if self.pending:
            raise _PulseSignal(self.pending[0])

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
        if not self.pending:
            return
        signum = self.pending[0]
        previous = self._previous.get(signum)
        if callable(previous):
            previous(signum, None)  # the process's own handler decides; it may raise (SystemExit)
        else:  # SIG_DFL: end the process as the signal would have, now that the relay is OFF
            os.kill(os.getpid(), signum)
            time.sleep(1.0)  # the default action ends the process before this returns
        if exc is not None and not isinstance(exc, _PulseSignal):
            return  # the pulse's own failure (an OFF that did not go out) is the news
        name = signal.Signals(signum).name
        gun = self._gun
        if not self.on_sent:
            raise GunFault(gun.device, f"{name} arrived before relay pulse {gun._pulses}; nothing was sent",
                           "INTERRUPTED") from exc
        raise RelayPulseInterruptedError(
            gun.device, gun._pulses, f"{name} cut relay pulse {gun._pulses} short; the relay is OFF but the "
            "trigger was closed for part of the pulse: TIE STATE UNKNOWN, inspect the crossing", signum) from exc
