"""The firmware simulator of the relay gun dialect: an LCUS-1 USB relay on a pty (``RelayFirmwareSim``),
and the pulses it switched (``RelayPulse``). Like the MCU's (``mocks.gun_firmware``), it calls
``on_fire()`` exactly once per real tie and keeps a ``ByteLog`` of the exchange in ``.log``.

Fault injection methods are safe to call from the test thread while the peer runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from mocks.gun_pty import PtyPeer


def _no_fire() -> None:
    pass


@dataclass(frozen=True)
class RelayPulse:
    """One ON..OFF interval of a relay channel, in the peer's monotonic seconds (``off_s`` None: still ON)."""

    channel: int
    on_s: float
    off_s: float | None

    @property
    def width_s(self) -> float | None:
        return None if self.off_s is None else self.off_s - self.on_s


class RelayFirmwareSim(PtyPeer):
    """An LCUS-1 USB relay: 4-byte frames ``A0 <ch> <op> <sum>``, no replies, latching contacts.

    ``on_fire()`` runs on each OFF→ON edge (the gun's trigger closing). Frames with a bad checksum are
    counted in ``bad_frames`` and ignored, as the real board does. ``left_on`` says whether a channel
    was ON when the simulator stopped or was disconnected: the hazard the driver must prevent.
    """

    def __init__(self, on_fire: Callable[[], None] = _no_fire, *, channels: int = 1) -> None:
        super().__init__()
        self.on_fire = on_fire
        self.channels = channels
        self.bad_frames = 0
        self.frames: list[tuple[float, bytes]] = []
        self.pulses: list[RelayPulse] = []
        self.left_on: bool | None = None
        self._state = dict.fromkeys(range(1, channels + 1), False)
        self._on_since: dict[int, float] = {}
        self._rx = b""

    def is_on(self, channel: int = 1) -> bool:
        return self._state[channel]

    @property
    def off_frames(self) -> int:
        """How many valid OFF frames arrived (for channel 1)."""
        return sum(1 for _, f in self.frames if f == bytes([0xA0, 1, 0, 0xA1]))

    def _on_bytes(self, data: bytes) -> None:
        self._rx += data
        while len(self._rx) >= 4:
            if self._rx[0] != 0xA0:
                self._rx = self._rx[1:]  # resynchronise on the start byte
                self.bad_frames += 1
                continue
            frame, self._rx = self._rx[:4], self._rx[4:]
            self._on_frame(frame)

    def _on_frame(self, frame: bytes) -> None:
        now = time.monotonic()
        start, ch, op, total = frame
        if (start + ch + op) & 0xFF != total or ch not in self._state or op not in (0, 1):
            self.bad_frames += 1
            return
        self.frames.append((now, frame))
        was_on = self._state[ch]
        self._state[ch] = op == 1
        if op == 1 and not was_on:
            self._on_since[ch] = now
            self.on_fire()
        elif op == 0 and was_on:
            self.pulses.append(RelayPulse(ch, self._on_since.pop(ch), now))

    def disconnect(self) -> None:
        """The USB link drops (the board stays powered: a latched relay stays ON)."""
        self._record_left_on()
        super().disconnect()

    def unplug(self) -> None:
        """The cable comes out: the board loses power and the relay drops out (OFF)."""
        self._record_left_on()
        super().unplug()
        now = time.monotonic()
        for ch, since in list(self._on_since.items()):
            self.pulses.append(RelayPulse(ch, since, now))
        self._on_since.clear()
        self._state = dict.fromkeys(self._state, False)

    def _record_left_on(self) -> None:
        if self.left_on is None:
            self.left_on = any(self._state.values())

    def _on_stop(self) -> None:
        self._record_left_on()
        for ch, since in self._on_since.items():
            self.pulses.append(RelayPulse(ch, since, None))
        self._on_since.clear()


__all__ = ["RelayFirmwareSim", "RelayPulse"]
