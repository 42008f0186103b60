"""The tying gun behind a microcontroller that speaks the line protocol in docs/gun-mcu-protocol.md.

The MCU owns the trigger timing and the safety (pulse cap, one tie per sequence number, watchdog);
this driver owns the host's half: it retries a tie only until the MCU acknowledges it, never after,
and says plainly when a tie's outcome is unknown.
"""

from __future__ import annotations

import logging
import re
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NoReturn, Self

import serial

from drivers.connection import released_on_failure
from drivers.errors import (
    DeviceNotConnectedError,
    DeviceProtocolError,
    DeviceTimeoutError,
    GunFault,
    GunJamError,
    GunLinkLostDuringTieError,
    GunTieUnconfirmedError,
)
from drivers.ports import GunHealth, TieResult
from drivers.serial_port import SERIAL_IO_ERRORS, open_serial

log = logging.getLogger(__name__)

SEQ_MAX = 2**31 - 1
MAX_LINE_BYTES = 64
#: The port's read timeout: the longest a read blocks before the deadline is checked again. Fixed,
#: because changing pyserial's timeout re-runs tcsetattr, which some USB-UART drivers pass to the chip.
READ_POLL_S = 0.01
JAM = "JAM"
DISARMED = "DISARMED"
BADCMD = "BADCMD"
READY = "READY"
#: Every code the MCU documents; others are still passed on as a GunFault carrying the code.
FAULT_CODES = frozenset({JAM, "NOWIRE", "OVERCURRENT", "PULSECAP", "LOWBATT", "BUSY", DISARMED, BADCMD})

_REPLY = re.compile(r"^(?:(ACK) (\d{1,10})|(DONE) (\d{1,10}) (\d{1,7})|(ERR) (\d{1,10}) ([A-Z_]{1,16})|"
                    r"(PONG) ([A-Z_]{1,16}))$")


@dataclass(frozen=True)
class McuReply:
    """One parsed line from the MCU: ``kind`` is ACK, DONE, ERR or PONG."""

    kind: str
    seq: int = 0
    ms: int = 0
    code: str = ""


def parse_reply(line: bytes) -> McuReply | None:
    """Parse one MCU line (without its newline); None if it is not a valid protocol line."""
    try:
        text = line.decode("ascii").rstrip("\r")
    except UnicodeDecodeError:
        return None
    m = _REPLY.match(text)
    if m is None:
        return None
    if m.group(1):
        return McuReply("ACK", seq=int(m.group(2)))
    if m.group(3):
        return McuReply("DONE", seq=int(m.group(4)), ms=int(m.group(5)))
    if m.group(6):
        return McuReply("ERR", seq=int(m.group(7)), code=m.group(8))
    return McuReply("PONG", code=m.group(10))


def fault_for(device: str, code: str, what: str) -> GunFault:
    """The exception for an MCU fault code: GunJamError for JAM, GunFault otherwise."""
    if code == JAM:
        return GunJamError(device, f"{what}: the gun is jammed; clear the nose before the next tie", code)
    return GunFault(device, f"{what}: the gun reported {code}", code)


class McuGun:
    """A tying gun triggered through the MCU line protocol. Implements ``GunPort``.

    ``port`` is a serial device (``/dev/serial/by-id/...``) or a pyserial URL. Times are seconds:
    ``ack_timeout_s`` per attempt to get ``ACK``; ``done_timeout_s`` from the ACK to ``DONE``/``ERR``
    (keep it above the MCU's 1.5 s pulse cap); ``retries`` extra attempts before the ACK only;
    ``ping_interval_s`` is the longest quiet spell before a tie is preceded by a ``PING`` (keep it
    below the MCU's 3 s watchdog). ``first_seq`` fixes the first sequence number (tests); by default
    it is random, so a restarted host does not reuse the seq the MCU just saw.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        ack_timeout_s: float = 0.2,
        done_timeout_s: float = 2.0,
        retries: int = 2,
        ping_interval_s: float = 1.0,
        max_noise_lines: int = 16,
        write_timeout_s: float = 0.5,
        first_seq: int | None = None,
        device: str = "gun",
    ) -> None:
        if ack_timeout_s <= 0 or done_timeout_s <= 0 or write_timeout_s <= 0:
            raise ValueError("timeouts must be positive")
        if retries < 0 or max_noise_lines < 0:
            raise ValueError("retries and max_noise_lines must be >= 0")
        if first_seq is not None and not 1 <= first_seq <= SEQ_MAX:
            raise ValueError(f"first_seq must be in 1..{SEQ_MAX}, got {first_seq}")
        self.port = port
        self.device = device
        self._baudrate = baudrate
        self._ack_timeout_s = ack_timeout_s
        self._done_timeout_s = done_timeout_s
        self._retries = retries
        self._ping_interval_s = ping_interval_s
        self._max_noise = max_noise_lines
        self._write_timeout_s = write_timeout_s
        self._seq = first_seq if first_seq is not None else secrets.randbelow(SEQ_MAX) + 1
        self._ser: serial.SerialBase | None = None
        self._rx = bytearray()
        self._last_heard = float("-inf")
        self._lost: str | None = None
        self._lock = threading.Lock()

    # ---- connection -------------------------------------------------------------------------

    def __enter__(self) -> Self:
        """Open the port and PING the MCU (which arms it).

        Raises:
            DeviceNotFoundError: no such port.
            DeviceNotConnectedError: the port cannot be opened or dropped at once.
            DeviceTimeoutError: the port opened but no MCU answered PING.
            DeviceProtocolError: something answered, but not in this protocol.
        """
        self._ser = open_serial(self.port, device=self.device, baudrate=self._baudrate,
                                timeout_s=READ_POLL_S, write_timeout_s=self._write_timeout_s)
        self._rx.clear()
        self._lost = None
        with released_on_failure(self._close), self._lock:
            self._ping()
        return self

    def __exit__(self, *exc: object) -> None:
        self._close()

    def _close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except SERIAL_IO_ERRORS as exc:
                log.debug("closing %s: %s", self.port, exc)

    # ---- GunPort ----------------------------------------------------------------------------

    def tie(self) -> TieResult:
        """Fire one tie and wait for its end.

        Raises:
            GunJamError: the gun reported JAM (``.code == "JAM"``).
            GunFault: the gun reported another fault, or was not READY before the tie.
            GunTieUnconfirmedError: ACKed but no DONE/ERR within ``done_timeout_s`` (outcome unknown).
            GunLinkLostDuringTieError: the link dropped after the ACK (outcome unknown).
            DeviceTimeoutError: no ACK after all attempts (the MCU never acknowledged).
            DeviceNotConnectedError: the gun is not open or the link dropped before the ACK.
            DeviceProtocolError: too many unparseable lines.
        """
        with self._lock:
            self._require_open()
            if time.monotonic() - self._last_heard > self._ping_interval_s:
                self._ping_ready("before tie")
            seq = self._take_seq()
            try:
                return self._tie_once(seq)
            except GunFault as exc:
                if exc.code != DISARMED:
                    raise
            log.warning("%s: tie %d refused (DISARMED); re-arming, retrying with a new seq", self.port, seq)
            self._ping_ready("re-arming after DISARMED")
            return self._tie_once(self._take_seq())

    def health(self) -> GunHealth:
        """PING the MCU: ready when it answers ``PONG READY``. Link problems give ``ready=False``.

        Raises:
            DeviceNotConnectedError: the gun was never opened, was closed, or lost its link earlier.
        """
        with self._lock:
            self._require_open()
            try:
                state = self._ping()
            except (DeviceTimeoutError, DeviceProtocolError, DeviceNotConnectedError) as exc:
                return GunHealth(ready=False, detail=f"{type(exc).__name__}: {exc.message}")
            return GunHealth(ready=state == READY, detail=f"PONG {state}")

    @property
    def next_seq(self) -> int:
        """The sequence number the next tie will use."""
        return self._seq

    # ---- exchanges --------------------------------------------------------------------------

    def _take_seq(self) -> int:
        seq = self._seq
        self._seq = 1 if seq >= SEQ_MAX else seq + 1
        return seq

    def _ping(self) -> str:
        """Send PING (re-sending on silence) and return the PONG state."""
        for _ in range(1 + self._retries):
            self._send(b"PING\n")
            reply = self._await(lambda r: r.kind == "PONG", time.monotonic() + self._ack_timeout_s, "PONG")
            if reply is not None:
                return reply.code
        raise DeviceTimeoutError(
            self.device, f"no PONG from {self.port} after {1 + self._retries} PINGs "
            f"({self._ack_timeout_s:.3g} s each); is the MCU powered and on this port?")

    def _ping_ready(self, what: str) -> None:
        state = self._ping()
        if state != READY:
            raise fault_for(self.device, state, f"{what}: gun not ready")

    def _tie_once(self, seq: int) -> TieResult:
        started = time.monotonic()
        final: McuReply | None = None
        acked_at: float | None = None
        attempts = 1 + self._retries
        for attempt in range(attempts):
            if attempt:
                log.warning("%s: no ACK for tie %d; resending the same seq (attempt %d/%d)",
                            self.port, seq, attempt + 1, attempts)
            self._send(f"T {seq}\n".encode())
            reply = self._await(lambda r: r.seq == seq and r.kind in ("ACK", "DONE", "ERR"),
                                time.monotonic() + self._ack_timeout_s, f"ACK {seq}")
            if reply is not None:
                acked_at = time.monotonic()
                if reply.kind != "ACK":
                    final = reply  # the ACK was lost, the result was not
                break
        if acked_at is None:
            raise DeviceTimeoutError(
                self.device, f"no ACK for tie {seq} after {attempts} attempts of "
                f"{self._ack_timeout_s:.3g} s; the gun never acknowledged and most likely did not fire")
        if final is None:
            try:
                final = self._await(lambda r: r.seq == seq and r.kind in ("DONE", "ERR"),
                                    acked_at + self._done_timeout_s, f"DONE {seq}")
            except DeviceNotConnectedError as exc:
                raise GunLinkLostDuringTieError(
                    self.device, seq, f"link lost after tie {seq} was acknowledged; TIE STATE UNKNOWN, "
                    f"inspect the crossing ({exc.message})") from exc
            if final is None:
                raise GunTieUnconfirmedError(
                    self.device, seq, f"tie {seq} was acknowledged but no DONE/ERR came within "
                    f"{self._done_timeout_s:.3g} s; TIE STATE UNKNOWN (not retried, to avoid a double tie); "
                    "inspect the crossing")
        if final.kind == "DONE":
            log.debug("%s: tie %d done in %d ms (host saw %.3f s)", self.port, seq, final.ms,
                      time.monotonic() - started)
            return TieResult(ok=True, duration_s=final.ms / 1000.0)
        if final.code == BADCMD:
            raise DeviceProtocolError(self.device, f"the MCU rejected 'T {seq}' as a bad command")
        raise fault_for(self.device, final.code, f"tie {seq}")

    def _await(self, wanted: Callable[[McuReply], bool], deadline: float, what: str) -> McuReply | None:
        """Read lines until one satisfies ``wanted`` (a predicate) or ``deadline`` passes (None).

        Unparseable lines count against ``max_noise_lines``; valid lines that are not wanted (stale
        answers to earlier exchanges) are skipped.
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
            self._last_heard = time.monotonic()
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
            if len(self._rx) > MAX_LINE_BYTES:
                line = bytes(self._rx)
                self._rx.clear()
                return line  # an over-long run without a newline: noise
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:  # returns as soon as a byte is there, else after READ_POLL_S
                chunk = ser.read(max(1, ser.in_waiting))
            except SERIAL_IO_ERRORS as exc:
                self._link_lost(f"read failed: {exc}")
            self._rx += chunk

    def _send(self, data: bytes) -> None:
        ser = self._require_open()
        try:
            ser.write(data)
            ser.flush()
        except serial.SerialTimeoutException as exc:
            self._link_lost(f"write timed out after {self._write_timeout_s:.3g} s ({exc})")
        except SERIAL_IO_ERRORS as exc:
            self._link_lost(f"write failed: {exc}")

    def _link_lost(self, why: str) -> NoReturn:
        self._lost = why
        self._close()
        raise DeviceNotConnectedError(self.device, f"link to {self.port} lost: {why}")

    def _require_open(self) -> serial.SerialBase:
        if self._ser is None:
            if self._lost is not None:
                why = f"link to {self.port} was lost earlier ({self._lost})"
            else:
                why = f"{self.port} is not open; use the gun as a context manager"
            raise DeviceNotConnectedError(self.device, why)
        return self._ser
