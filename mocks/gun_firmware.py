"""Firmware simulators for the two tying-gun dialects, on a pty, with fault injection.

``McuFirmwareSim`` plays the MCU of docs/gun-mcu-protocol.md (protocol 2, or 1 on request);
``RelayFirmwareSim`` plays an LCUS-1 USB relay. Both call ``on_fire()`` exactly once per real tie (never
for a repeated seq), which is how the simulated world scores ties, and both keep a ``ByteLog`` of the
exchange in ``.log``. ``RelayFirmwareSim`` is ``mocks.relay_firmware``'s (re-exported here).

Fault injection methods are safe to call from the test thread while the peer runs.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from mocks.gun_pty import PtyPeer
from mocks.relay_firmware import RelayFirmwareSim, RelayPulse

SEQ_MAX = 2**31 - 1


def _no_fire() -> None:
    pass


class McuFirmwareSim(PtyPeer):
    """The tying-gun MCU of protocol 2: ACK at once, DONE after ``cycle_ms``, one tie per seq, watchdog,
    pulse cap, and what survives a reset: a boot id and a fire counter in (simulated) non-volatile memory.

    ``cycle_ms`` is how long the simulated gun takes to tie; above ``pulse_cap_ms`` it ends in
    ``ERR PULSECAP``. ``watchdog_s`` is the host-silence limit after which the MCU disarms. The MCU
    starts disarmed; the host's first ``PING`` arms it. ``protocol=1`` plays the older firmware whose
    ``PONG`` carries no boot id and fire counter (and which sends no ``BOOT`` line).

    A reset (``reset()``, a DTR pulse at open, a brown-out, a re-plug) loses everything in RAM: armed,
    the last seq and its answer, a cycle in progress. The boot id changes and the fire counter stays.
    """

    def __init__(
        self,
        on_fire: Callable[[], None] = _no_fire,
        *,
        cycle_ms: int = 30,
        pulse_cap_ms: int = 1500,
        watchdog_s: float = 3.0,
        protocol: int = 2,
        boot_id: int = 1,
        fire_counter: int = 0,
    ) -> None:
        super().__init__()
        if protocol not in (1, 2):
            raise ValueError(f"protocol must be 1 or 2, got {protocol}")
        self.on_fire = on_fire
        self.cycle_ms = cycle_ms
        self.pulse_cap_ms = pulse_cap_ms
        self.watchdog_s = watchdog_s
        self.protocol = protocol
        self.boot_id = boot_id  # non-volatile: incremented at every boot
        self.fire_counter = fire_counter  # non-volatile: incremented before every trigger pulse
        self.armed = False
        self.fired_seqs: list[int] = []
        self.watchdog_trips = 0
        self.resets = 0
        self._lock = threading.Lock()
        self._rx = b""
        self._last_heard = time.monotonic()
        self._last_seq: int | None = None
        self._last_final: bytes | None = None
        self._running = False
        self._repeat_waiting = 0
        self._latched: str | None = None
        self._ignore_ties = 0
        self._lose_acks = 0
        self._fail_next: tuple[str, bool] | None = None
        self._garbage_next: bytes = b""
        self._done_delay_s = 0.0
        self._disconnect_after_ack = False
        self._silent = False
        self._unplug_after: float | None = None
        self._booting_until = 0.0
        self._reset_after_fire: float | None = None
        self._disarm_next = False
        self._reset_on_tie: float | None = None
        self._garbage_final = b""
        self._generation = 0  # bumped at each reset: a cycle scheduled before it never finishes

    # ---- fault injection (call from the test) -----------------------------------------------

    def ignore_next_ties(self, n: int = 1) -> None:
        """The next ``n`` ``T`` lines are lost on the way in: not heard, not answered, not fired."""
        with self._lock:
            self._ignore_ties += n

    def lose_next_acks(self, n: int = 1) -> None:
        """The MCU hears and fires the next tie, but its next ``n`` ACK lines are lost on the way out."""
        with self._lock:
            self._lose_acks += n

    def fail_next_tie(self, code: str = "JAM", *, latch: bool = True) -> None:
        """The next tie fires and ends in ``ERR <seq> <code>``; ``latch`` keeps the fault until cleared."""
        with self._lock:
            self._fail_next = (code, latch)

    def set_latched_fault(self, code: str | None) -> None:
        """Latch a fault (``PONG <code>``, ties refused with it) or clear it (None): the operator's hand."""
        with self._lock:
            self._latched = code

    def garbage_before_next_reply(self, data: bytes) -> None:
        """Send ``data`` (line noise) just before the next reply line."""
        with self._lock:
            self._garbage_next += data

    def delay_next_done(self, extra_s: float) -> None:
        """Hold the next tie's final line back ``extra_s`` beyond the cycle (a late DONE)."""
        with self._lock:
            self._done_delay_s = extra_s

    def disconnect_after_next_ack(self) -> None:
        """Pull the plug once the host has read the next ACK (the tie still fires)."""
        with self._lock:
            self._disconnect_after_ack = True

    def go_silent(self, silent: bool = True) -> None:
        """Answer nothing at all (a hung MCU, or the wrong port)."""
        with self._lock:
            self._silent = silent

    def send_raw(self, data: bytes) -> None:
        """Write bytes to the host now (a boot banner, noise)."""
        self._write(data)

    def reset(self, boot_s: float = 0.0) -> None:
        """Reset now (a DTR pulse as the host opens the port, a brown-out, the reset button).

        RAM is lost; the MCU is deaf for ``boot_s`` (its bootloader), then announces ``BOOT``.
        """
        with self._lock:
            self._reboot(boot_s)

    def reset_on_next_tie(self, boot_s: float = 0.3) -> None:
        """The MCU resets as the next ``T`` arrives, before acting on it: nothing fires."""
        with self._lock:
            self._reset_on_tie = boot_s

    def garbage_before_next_final(self, data: bytes) -> None:
        """Send ``data`` (noise without a newline, say) just before the next tie's DONE/ERR line."""
        with self._lock:
            self._garbage_final = data

    def disarm_before_next_tie(self) -> None:
        """The watchdog trips just before the next ``T`` arrives: it is refused DISARMED (nothing fires)."""
        with self._lock:
            self._disarm_next = True

    def reset_after_next_fire(self, boot_s: float = 0.5, *, lose_ack: bool = True) -> None:
        """The next tie fires, then the MCU resets before its DONE (with ``lose_ack``, its ACK is lost too)."""
        with self._lock:
            self._reset_after_fire = boot_s
            if lose_ack:
                self._lose_acks += 1

    @property
    def fire_count(self) -> int:
        return len(self.fired_seqs)

    @property
    def booting(self) -> bool:
        return time.monotonic() < self._booting_until

    # ---- firmware ---------------------------------------------------------------------------

    def _reboot(self, boot_s: float) -> None:
        """Callers hold ``_lock``."""
        self.resets += 1
        self._generation += 1
        self.boot_id += 1
        self.armed = False
        self._last_seq = self._last_final = None
        self._running = False
        self._repeat_waiting = 0
        self._rx = b""
        self._booting_until = time.monotonic() + boot_s
        if self.protocol >= 2:
            self._schedule(boot_s, lambda: self._reply(f"BOOT {self.boot_id} {self.fire_counter}"))

    def _on_replug(self) -> None:
        with self._lock:
            self._reboot(0.05)  # powered from USB: a re-plug is a power-up

    def _reply(self, line: str) -> None:
        with self._lock:
            garbage, self._garbage_next = self._garbage_next, b""
        self._write(garbage + line.encode("ascii") + b"\n")

    def _on_bytes(self, data: bytes) -> None:
        if self.booting:
            return  # the bootloader does not listen to the protocol
        self._rx += data
        while b"\n" in self._rx:
            raw, self._rx = self._rx.split(b"\n", 1)
            self._on_line(raw.rstrip(b"\r"))
        if len(self._rx) > 64:
            self._rx = b""
            self._reply("ERR 0 BADCMD")

    def _pong(self) -> str:
        state = self._latched or ("BUSY" if self._running else "READY")
        return f"PONG {state}" if self.protocol == 1 else f"PONG {state} {self.boot_id} {self.fire_counter}"

    def _on_line(self, raw: bytes) -> None:
        with self._lock:
            if self._silent:
                return
        text = raw.decode("ascii", "replace")
        if text == "PING":
            self._heard()
            self.armed = True
            self._reply(self._pong())
            return
        parts = text.split(" ")
        if len(parts) == 2 and parts[0] == "T" and parts[1].isdigit() and 1 <= int(parts[1]) <= SEQ_MAX:
            with self._lock:
                if self._ignore_ties:
                    self._ignore_ties -= 1
                    return
                if self._disarm_next:
                    self._disarm_next, self.armed = False, False
                    self.watchdog_trips += 1
                if self._reset_on_tie is not None:
                    boot_s, self._reset_on_tie = self._reset_on_tie, None
                    self._reboot(boot_s)
                    return
            self._heard()
            self._on_tie(int(parts[1]))
            return
        self._heard()
        self._reply("ERR 0 BADCMD")

    def _heard(self) -> None:
        self._last_heard = time.monotonic()

    def _ack(self, seq: int) -> None:
        with self._lock:
            lost = self._lose_acks > 0
            if lost:
                self._lose_acks -= 1
            unplug, self._disconnect_after_ack = self._disconnect_after_ack, False
        if not lost:
            self._reply(f"ACK {seq}")
        if unplug:
            self._unplug_after = time.monotonic() + 0.02  # let the pty hand the ACK to the slave side

    def _on_tie(self, seq: int) -> None:
        if seq == self._last_seq:
            self._ack(seq)  # a repeat: never fire again, answer with the same result
            if self._last_final is not None:
                self._reply(self._last_final.decode())
            else:
                self._repeat_waiting += 1
            return
        if self._running:
            self._ack(seq)
            self._reply(f"ERR {seq} BUSY")
            return
        refusal = "DISARMED" if not self.armed else self._latched
        if refusal is not None:
            self._last_seq, self._last_final = seq, f"ERR {seq} {refusal}".encode()
            self._ack(seq)
            self._reply(self._last_final.decode())
            return
        self._last_seq, self._last_final, self._running = seq, None, True
        self.fire_counter += 1  # committed to non-volatile memory before the trigger moves
        self.fired_seqs.append(seq)
        self.on_fire()
        with self._lock:
            failure, self._fail_next = self._fail_next, None
            delay, self._done_delay_s = self._done_delay_s, 0.0
            reset_s, self._reset_after_fire = self._reset_after_fire, None
        self._ack(seq)
        if reset_s is not None:
            with self._lock:
                self._reboot(reset_s)  # mid-cycle: no DONE will ever come for this seq
            return
        if self.cycle_ms > self.pulse_cap_ms:
            final, cycle_s = f"ERR {seq} PULSECAP", self.pulse_cap_ms / 1000
        elif failure is not None:
            final, cycle_s = f"ERR {seq} {failure[0]}", self.cycle_ms / 1000
            if failure[1]:
                self._latched = failure[0]
        else:
            final, cycle_s = f"DONE {seq} {self.cycle_ms}", self.cycle_ms / 1000
        generation = self._generation
        self._schedule(cycle_s + delay, lambda: self._finish(final, generation))

    def _finish(self, final: str, generation: int) -> None:
        if generation != self._generation:
            return  # the MCU reset during the cycle
        self._last_final = final.encode()
        self._running = False
        with self._lock:
            garbage, self._garbage_final = self._garbage_final, b""
        if garbage:
            self._write(garbage)
        for _ in range(1 + self._repeat_waiting):
            self._reply(final)
        self._repeat_waiting = 0

    def _on_tick(self, now: float) -> None:
        if self._unplug_after is not None and now >= self._unplug_after and self.host_unread() == 0:
            self._unplug_after = None
            self.disconnect()  # the host has read the ACK; now the cable comes out
        if self.armed and now - self._last_heard > self.watchdog_s:
            self.armed = False
            self.watchdog_trips += 1


__all__ = ["SEQ_MAX", "McuFirmwareSim", "RelayFirmwareSim", "RelayPulse"]
