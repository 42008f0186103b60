"""The tying gun behind a microcontroller that speaks the line protocol in docs/gun-mcu-protocol.md.

The MCU owns the trigger timing and the safety (pulse cap, one tie per sequence number, watchdog);
this driver owns the host's half. It retries a tie only while it can prove the tie did not fire:
before each ``T`` it PINGs and notes the MCU's boot id and persistent fire counter (protocol 2), and
whenever an answer is missing or the MCU comes back reset (``DISARMED``, no ACK, the link dropped
before the ACK) it asks again and compares. An unchanged counter means nothing fired and the tie may
be sent again with a new seq; a counter that moved, or an MCU that cannot tell, raises a
``TieOutcomeUnknownError`` and the tie is never re-sent.

Connecting waits out an MCU that resets when the port opens (DTR on most USB boards) for up to
``boot_timeout_s``; a port that vanished (USB unplug) is re-opened, a bounded number of times, on
the next call.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from collections.abc import Callable
from typing import Self

from drivers.connection import released_on_failure
from drivers.errors import (
    DeviceNotConnectedError,
    DeviceProtocolError,
    DeviceTimeoutError,
    GunLinkLostDuringTieError,
    GunTieUnconfirmedError,
)
from drivers.gun_mcu_link import READ_POLL_S, McuLink
from drivers.gun_mcu_protocol import (
    BADCMD,
    DISARMED,
    DISARMED_REPLY,
    LINK_LOST,
    NO_ACK,
    READY,
    SEQ_MAX,
    McuReply,
    McuStatus,
    fault_for,
    judge_unanswered_tie,
    parse_reply,
)
from drivers.ports import GunHealth, TieResult
from drivers.serial_port import open_serial, reopen

log = logging.getLogger(__name__)

__all__ = ["McuGun", "McuReply", "fault_for", "parse_reply"]


class _Ambiguous(Exception):
    """Internal: a tie got no conclusive answer (``kind``: NO_ACK, DISARMED_REPLY, LINK_LOST); whether
    it fired must be asked of the MCU. ``sent``: ``T`` left the host at least once."""

    def __init__(self, kind: str, why: str, *, sent: bool) -> None:
        super().__init__(why)
        self.kind, self.why, self.sent = kind, why, sent


class McuGun:
    """A tying gun triggered through the MCU line protocol. Implements ``GunPort``.

    ``port`` is a serial device (``/dev/serial/by-id/...``) or a pyserial URL. Times are seconds:
    ``ack_timeout_s`` per attempt to get ``ACK`` (and ``PONG``); ``done_timeout_s`` from the ACK to
    ``DONE``/``ERR`` (keep it above the MCU's 1.5 s pulse cap); ``retries`` extra attempts before the
    ACK only; ``boot_timeout_s`` how long an MCU that has just reset may take to answer (its
    bootloader); ``reopen_attempts`` and ``reopen_interval_s`` bound re-opening a port that vanished.
    ``allow_protocol_1`` accepts firmware without a boot id and fire counter (then every ambiguous tie
    is reported as of unknown outcome). ``first_seq`` fixes the first sequence number (tests); by
    default it is random, so a restarted host does not reuse the seq the MCU just saw.
    """

    def __init__(
        self,
        port: str,
        *,
        baudrate: int = 115200,
        ack_timeout_s: float = 0.2,
        done_timeout_s: float = 2.0,
        retries: int = 2,
        boot_timeout_s: float = 3.0,
        reopen_attempts: int = 5,
        reopen_interval_s: float = 0.5,
        allow_protocol_1: bool = False,
        max_noise_lines: int = 16,
        write_timeout_s: float = 0.5,
        first_seq: int | None = None,
        device: str = "gun",
    ) -> None:
        if min(ack_timeout_s, done_timeout_s, write_timeout_s, boot_timeout_s) <= 0:
            raise ValueError("timeouts must be positive")
        if retries < 0 or max_noise_lines < 0 or reopen_attempts < 1 or reopen_interval_s < 0:
            raise ValueError("retries and max_noise_lines must be >= 0, reopen_attempts >= 1, "
                             "reopen_interval_s >= 0")
        if first_seq is not None and not 1 <= first_seq <= SEQ_MAX:
            raise ValueError(f"first_seq must be in 1..{SEQ_MAX}, got {first_seq}")
        self.port = port
        self.device = device
        self._baudrate = baudrate
        self._ack_timeout_s = ack_timeout_s
        self._done_timeout_s = done_timeout_s
        self._retries = retries
        self._boot_timeout_s = boot_timeout_s
        self._reopen_attempts = reopen_attempts
        self._reopen_interval_s = reopen_interval_s
        self._allow_protocol_1 = allow_protocol_1
        self._max_noise = max_noise_lines
        self._write_timeout_s = write_timeout_s
        self._seq = first_seq if first_seq is not None else secrets.randbelow(SEQ_MAX) + 1
        self._link: McuLink | None = None
        self._opened = False  # between __enter__ and __exit__, even while the link is down
        self.mcu_status: McuStatus | None = None  # the last PONG
        self._lock = threading.Lock()

    # ---- connection -------------------------------------------------------------------------

    def __enter__(self) -> Self:
        """Open the port and PING the MCU (which arms it), waiting up to ``boot_timeout_s`` for it to boot.

        Raises:
            DeviceNotFoundError: no such port.
            DeviceNotConnectedError: the port cannot be opened or dropped at once.
            DeviceTimeoutError: the port opened but no MCU answered PING within the boot budget.
            DeviceProtocolError: something answered, but not in this protocol (or protocol 1, not allowed).
        """
        with self._lock:
            self._connect()
        self._opened = True
        return self

    def __exit__(self, *exc: object) -> None:
        self._opened = False
        self._close()
        self._link = None

    def _connect(self) -> None:
        if self._link is not None:
            self._link.close()
        ser = open_serial(self.port, device=self.device, baudrate=self._baudrate, timeout_s=READ_POLL_S,
                          write_timeout_s=self._write_timeout_s)
        self._link = McuLink(ser, port=self.port, device=self.device, max_noise_lines=self._max_noise,
                             write_timeout_s=self._write_timeout_s)
        with released_on_failure(self._close):
            status = self._ping(self._boot_timeout_s)
            if status.protocol < 2 and not self._allow_protocol_1:
                raise DeviceProtocolError(
                    self.device, f"the MCU on {self.port} speaks protocol 1 (its PONG has no boot id and fire "
                    "counter), so a tie cut short by a reset could be fired twice; flash protocol 2 firmware "
                    "(docs/gun-mcu-protocol.md) or pass allow_protocol_1=True")

    def _close(self) -> None:
        if self._link is not None:
            self._link.close()

    def _ensure_open(self) -> None:
        """The port open, re-opened (bounded) if it vanished earlier.

        Raises:
            DeviceNotConnectedError: never opened, closed, or it cannot be re-opened.
        """
        link = self._link
        if link is not None and link.lost is None:
            return
        if not self._opened:
            raise DeviceNotConnectedError(self.device, f"{self.port} is not open; use the gun as a context manager")
        why = (link.lost if link is not None else None) or "closed"
        reopen(self._connect, port=self.port, device=self.device, why=why, attempts=self._reopen_attempts,
               interval_s=self._reopen_interval_s)

    # ---- GunPort ----------------------------------------------------------------------------

    def tie(self) -> TieResult:
        """Fire one tie and wait for its end.

        Raises:
            GunJamError: the gun reported JAM (``.code == "JAM"``).
            GunFault: the gun reported another fault, or was not READY before the tie.
            GunTieUnconfirmedError: ACKed (or fired, by its counter) but no DONE/ERR came (outcome unknown).
            GunLinkLostDuringTieError: the link dropped after the tie was sent and could not be
                re-opened to ask, or dropped after the ACK (outcome unknown).
            GunResetDuringTieError: the MCU reset mid-tie and its counter says it fired, or it cannot tell.
            DeviceTimeoutError: no ACK, and the MCU's fire counter proves the tie did not fire.
            DeviceNotConnectedError: not open, or the link is down and cannot be re-opened (nothing sent).
            DeviceProtocolError: too many unparseable lines, or the MCU rejected ``T`` as a bad command.
        """
        with self._lock:
            self._ensure_open()
            baseline = self._ready_status("before tie")
            for attempt in (1, 2):
                seq = self._take_seq()
                try:
                    return self._tie_once(seq)
                except _Ambiguous as amb:
                    baseline = self._verify(seq, baseline, amb, may_retry=attempt == 1)
                    log.warning("%s: tie %d did not fire (%s; fire counter unchanged); retrying with a new seq",
                                self.port, seq, amb.why)
            raise AssertionError("unreachable: the second attempt returns or raises")

    def health(self) -> GunHealth:
        """PING the MCU: ready when it answers ``PONG READY``. Link problems give ``ready=False``.

        A port that vanished is re-opened first (bounded).

        Raises:
            DeviceNotConnectedError: the gun was never opened, or was closed.
        """
        with self._lock:
            if not self._opened:
                raise DeviceNotConnectedError(self.device, f"{self.port} is not open")
            try:
                self._ensure_open()
                status = self._ready_status(None)
            except (DeviceTimeoutError, DeviceProtocolError, DeviceNotConnectedError) as exc:
                return GunHealth(ready=False, detail=f"{type(exc).__name__}: {exc.message}")
            return GunHealth(ready=status.state == READY, detail=f"PONG {status.state}", fires=status.fires)

    @property
    def next_seq(self) -> int:
        """The sequence number the next tie will use."""
        return self._seq

    # ---- exchanges --------------------------------------------------------------------------

    def _take_seq(self) -> int:
        seq = self._seq
        self._seq = 1 if seq >= SEQ_MAX else seq + 1
        return seq

    def _ping(self, budget_s: float) -> McuStatus:
        """Send PING (again after each silent ``ack_timeout_s``) until a PONG or ``budget_s`` has passed."""
        deadline = time.monotonic() + budget_s
        attempts = 0
        while True:
            attempts += 1
            self._send(b"PING\n")
            wait_until = time.monotonic() + self._ack_timeout_s  # the first PING always gets its full wait
            reply = self._await(lambda r: r.kind == "PONG", wait_until if attempts == 1 else min(wait_until, deadline),
                                "PONG")
            if reply is not None:
                status = McuStatus(reply.code, reply.boot, reply.fires)
                if self.mcu_status is not None and status.reset_since(self.mcu_status):
                    log.warning("%s: the MCU has reset since the last exchange (boot %s -> %s)", self.port,
                                self.mcu_status.boot, status.boot)
                self.mcu_status = status
                return status
            if time.monotonic() >= deadline:
                raise DeviceTimeoutError(
                    self.device, f"no PONG from {self.port} after {attempts} PINGs within {budget_s:.3g} s; "
                    "is the MCU powered, booted and on this port?")

    def _ready_status(self, what: str | None) -> McuStatus:
        """PING (re-opening a link lost meanwhile); with ``what``, require READY. The status is a tie's baseline."""
        try:
            status = self._ping(self._ack_timeout_s * (1 + self._retries))
        except DeviceNotConnectedError:
            self._ensure_open()  # the link dropped before anything was sent: re-open and ask again
            status = self._ping(self._ack_timeout_s * (1 + self._retries))
        if what is not None and status.state != READY:
            raise fault_for(self.device, status.state, f"{what}: gun not ready")
        return status

    def _tie_once(self, seq: int) -> TieResult:
        """Send ``T seq`` (resending the same seq until ACK) and wait for its end.

        Raises:
            _Ambiguous: no ACK, DISARMED, or the link dropped before the ACK: ask the MCU.
        """
        started = time.monotonic()
        final: McuReply | None = None
        acked_at: float | None = None
        attempts = 1 + self._retries
        sent = False
        for attempt in range(attempts):
            if attempt:
                log.warning("%s: no ACK for tie %d; resending the same seq (attempt %d/%d)",
                            self.port, seq, attempt + 1, attempts)
            try:
                self._send(f"T {seq}\n".encode())
                sent = True
                reply = self._await(lambda r: r.seq == seq and r.kind in ("ACK", "DONE", "ERR"),
                                    time.monotonic() + self._ack_timeout_s, f"ACK {seq}")
            except DeviceNotConnectedError as exc:
                raise _Ambiguous(LINK_LOST, f"link lost before the ACK ({exc.message})", sent=sent) from exc
            if reply is not None:
                acked_at = time.monotonic()
                if reply.kind != "ACK":
                    final = reply  # the ACK was lost, the result was not
                break
        if acked_at is None:
            raise _Ambiguous(NO_ACK, f"no ACK after {attempts} attempts of {self._ack_timeout_s:.3g} s", sent=True)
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
        if final.code == DISARMED:
            raise _Ambiguous(DISARMED_REPLY, "the MCU answered DISARMED (a reset, or its watchdog)", sent=True)
        if final.code == BADCMD:
            raise DeviceProtocolError(self.device, f"the MCU rejected 'T {seq}' as a bad command")
        raise fault_for(self.device, final.code, f"tie {seq}")

    def _verify(self, seq: int, baseline: McuStatus, amb: _Ambiguous, *, may_retry: bool) -> McuStatus:
        """Ask the MCU whether tie ``seq`` fired; return the new baseline if it provably did not and a
        retry is allowed.

        Raises:
            GunTieUnconfirmedError, GunLinkLostDuringTieError: the MCU could not be asked (after a send).
            DeviceNotConnectedError: the link is down and could not be re-opened, and nothing was sent.
            as ``judge_unanswered_tie``: the answer says it fired, or cannot say, or forbids a retry.
        """
        what = f"tie {seq}: {amb.why}"
        try:
            if amb.kind == LINK_LOST:
                self._ensure_open()  # re-opening PINGs with the boot budget
                now = self.mcu_status
                assert now is not None
            else:
                now = self._ping(self._boot_timeout_s)  # it may be rebooting
        except (DeviceTimeoutError, DeviceNotConnectedError, DeviceProtocolError) as exc:
            if not amb.sent:
                raise DeviceNotConnectedError(self.device, f"{what}; nothing was sent ({exc.message})") from exc
            error = GunLinkLostDuringTieError if amb.kind == LINK_LOST else GunTieUnconfirmedError
            raise error(self.device, seq, f"{what}, and the MCU could not be asked whether it fired "
                                          f"({exc.message}); TIE STATE UNKNOWN, inspect the crossing") from exc
        judge_unanswered_tie(self.device, seq, what, baseline, now, amb.kind, may_retry=may_retry)
        return now

    # ---- lines ------------------------------------------------------------------------------

    def _io(self) -> McuLink:
        if self._link is None:
            raise DeviceNotConnectedError(self.device, f"{self.port} is not open; use the gun as a context manager")
        return self._link

    def _send(self, data: bytes) -> None:
        self._io().send(data)

    def _await(self, wanted: Callable[[McuReply], bool], deadline: float, what: str) -> McuReply | None:
        return self._io().await_reply(wanted, deadline, what)
