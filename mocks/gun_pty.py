"""A device peer on a pseudo-terminal, and the golden byte log of what crossed it.

The real driver opens the pty's slave side with the real ``serial.Serial``; the simulated firmware
reads and writes the master side in a thread. So the tests exercise the driver's real pyserial calls,
byte for byte, with no fake serial class in between.

``port`` is a stable name for the device, a symlink to the current ``/dev/pts/N``, as udev's
``/dev/serial/by-id/...`` link is for a real adapter: ``unplug()`` removes it and closes the pty (the
host's reads and writes fail, re-opening finds no such port), ``replug()`` makes a new pty and points
the link at it (as re-plugging the adapter does, under a new ``/dev/ttyUSBn``).
"""

from __future__ import annotations

import fcntl
import heapq
import itertools
import os
import select
import shutil
import struct
import tempfile
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Self

Direction = Literal["host", "device"]


@dataclass(frozen=True)
class LogEntry:
    """One chunk of bytes: ``t_s`` seconds after the peer started, who sent it, and the bytes."""

    t_s: float
    direction: Direction
    data: bytes


class ByteLog:
    """Every byte that crossed the link, in order, held by the peer that saw it (never module-global)."""

    def __init__(self) -> None:
        self._entries: list[LogEntry] = []
        self._lock = threading.Lock()
        self._t0 = time.monotonic()

    def record(self, direction: Direction, data: bytes) -> None:
        with self._lock:
            self._entries.append(LogEntry(time.monotonic() - self._t0, direction, bytes(data)))

    @property
    def entries(self) -> list[LogEntry]:
        with self._lock:
            return list(self._entries)

    def sent_by(self, direction: Direction) -> bytes:
        """All bytes one side sent, concatenated."""
        return b"".join(e.data for e in self.entries if e.direction == direction)

    def transcript(self) -> list[str]:
        """Complete text lines in arrival order, ``"> ..."`` from the host and ``"< ..."`` from the device.

        Chunks are reassembled per direction, so a line split across reads still shows as one line.
        Non-ASCII bytes appear as ``\\xNN`` escapes.
        """
        pending: dict[Direction, bytes] = {"host": b"", "device": b""}
        lines: list[str] = []
        for entry in self.entries:
            buf = pending[entry.direction] + entry.data
            *complete, pending[entry.direction] = buf.split(b"\n")
            mark = ">" if entry.direction == "host" else "<"
            lines.extend(f"{mark} {line.decode('ascii', 'backslashreplace')}" for line in complete)
        return lines


class PtyPeer:
    """Base of the firmware simulators: a pty pair, a reader thread and a timer queue.

    Subclasses implement ``_on_bytes(data)`` (called in the peer thread with what the host wrote) and
    may ``_schedule(delay_s, action)`` work for later and ``_on_tick(now)`` for periodic checks.
    ``port`` is the device path the host opens. Use as a context manager: entering starts the thread,
    leaving stops it and closes both pty ends.
    """

    tick_s = 0.01

    def __init__(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self._dir = tempfile.mkdtemp(prefix="rebar-serial-by-id-")
        self.port = os.path.join(self._dir, f"usb-rebar_{type(self).__name__}-if00")
        os.symlink(os.ttyname(self._slave), self.port)
        self.log = ByteLog()
        self._io_lock = threading.RLock()
        self._stop = threading.Event()
        self._timers: list[tuple[float, int, Callable[[], None]]] = []
        self._timer_ids = itertools.count()
        self._thread = threading.Thread(target=self._run, name=f"{type(self).__name__}:{self.port}", daemon=True)
        self.connected = True

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def pts_name(self) -> str | None:
        """The current ``/dev/pts/N`` behind ``port`` (None while unplugged)."""
        with self._io_lock:
            return os.ttyname(self._slave) if self._slave >= 0 else None

    def stop(self) -> None:
        """Stop the thread, close both ends of the pty and remove the port's name (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)
        self._drain()
        self._on_stop()
        with self._io_lock:
            self._close_pty()
        shutil.rmtree(self._dir, ignore_errors=True)

    def disconnect(self) -> None:
        """Pull the plug: close the master side now. The host's next read or write fails with EIO."""
        with self._io_lock:
            self._close_master()

    def unplug(self) -> None:
        """Pull the USB cable: the port's name disappears and the pty closes (until ``replug()``)."""
        with self._io_lock:
            self._close_pty()
            if os.path.lexists(self.port):
                os.unlink(self.port)

    def replug(self) -> None:
        """Plug the cable back in: a new pty under the same ``port`` name; the device powers up afresh."""
        with self._io_lock:
            self._close_pty()
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            if os.path.lexists(self.port):
                os.unlink(self.port)
            os.symlink(os.ttyname(self._slave), self.port)
            self.connected = True
        self._on_replug()

    def _close_pty(self) -> None:
        self._close_master()
        if self._slave >= 0:
            os.close(self._slave)
            self._slave = -1

    def host_unread(self) -> int:
        """How many bytes the device sent that the host has not read yet (the slave's input queue)."""
        with self._io_lock:
            if self._slave < 0 or self._master < 0:
                return 0
            raw = fcntl.ioctl(self._slave, termios.FIONREAD, b"\0\0\0\0")
        return int(struct.unpack("i", raw)[0])

    def _close_master(self) -> None:
        if self._master >= 0:
            os.close(self._master)
            self._master = -1
        self.connected = False

    def _write(self, data: bytes) -> None:
        """Send bytes to the host (from the peer thread or a test), logging them."""
        with self._io_lock:
            if self._master < 0:
                return
            self.log.record("device", data)
            os.write(self._master, data)

    def _schedule(self, delay_s: float, action: Callable[[], None]) -> None:
        with self._io_lock:
            heapq.heappush(self._timers, (time.monotonic() + delay_s, next(self._timer_ids), action))

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._io_lock:
                fd = self._master
                wait = self.tick_s
                if self._timers:
                    wait = max(0.0, min(wait, self._timers[0][0] - time.monotonic()))
            data = b""
            if fd < 0:
                self._stop.wait(wait)  # unplugged: the device is unpowered, the cable may come back
            else:
                try:
                    ready, _, _ = select.select([fd], [], [], wait)
                    data = os.read(fd, 4096) if ready else b""
                except (OSError, ValueError):
                    data = b""  # the master was closed under us (disconnect, unplug)
            if data:
                self.log.record("host", data)
                self._on_bytes(data)
            self._run_due_timers()
            self._on_tick(time.monotonic())

    def _drain(self) -> None:
        """Process whatever the host wrote that the thread had not read yet (so nothing is lost)."""
        while self._master >= 0:
            try:
                ready, _, _ = select.select([self._master], [], [], 0)
                data = os.read(self._master, 4096) if ready else b""
            except OSError:
                return
            if not data:
                return
            self.log.record("host", data)
            self._on_bytes(data)

    def _run_due_timers(self) -> None:
        while True:
            with self._io_lock:
                if not self._timers or self._timers[0][0] > time.monotonic():
                    return
                _, _, action = heapq.heappop(self._timers)
            action()

    def _on_bytes(self, data: bytes) -> None:
        raise NotImplementedError

    def _on_tick(self, now: float) -> None:
        """Periodic hook, every ``tick_s`` at most."""

    def _on_stop(self) -> None:
        """Hook run once the thread has stopped, before the pty closes."""

    def _on_replug(self) -> None:
        """Hook run after ``replug()``: the device powered up again."""
