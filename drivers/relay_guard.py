"""A guard process that switches a latching USB relay OFF when its host cannot.

The LCUS-1 relay latches: if the host process stops between ON and OFF, the gun's trigger stays
closed. ``PulseGuard`` starts a small child (this file, run as a script, standard library only) in a
session of its own. The child holds a duplicate of the relay port's file descriptor and one end of a
socket pair whose other end the driver keeps. It sends OFF:

- when the socket closes: the kernel closes it when the driver's process dies, SIGKILL included;
- when an armed pulse's deadline passes without a DISARM: a hung or stopped host, a long pause;
- when it is itself told to terminate (SIGTERM).

It ignores SIGINT and SIGHUP, so a Ctrl-C or a closed terminal reaches the driver, which does its own
OFF, and never leaves the relay unguarded meanwhile. What no software covers is in
docs/gun-mcu-protocol.md ("The relay dialect").

Protocol on the socket, one ASCII line each way: the guard says ``READY`` once; ``ARM <ms>`` is
answered ``ARMED`` (the deadline is ``ms`` milliseconds from its arrival); ``DISARM`` needs no answer;
the guard says ``EXPIRED`` when it had to cut a pulse. ``BYE`` is a clean hang-up (the driver has sent
its own OFF): the guard exits without writing. A hang-up without ``BYE`` means the host died.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import subprocess
import sys
import time

READY, ARMED, EXPIRED, BYE = b"READY", b"ARMED", b"EXPIRED", b"BYE"


class PulseGuardError(Exception):
    """The guard did not start or stopped answering; the message says which."""


class PulseGuard:
    """The driver's side: a running guard child for the relay on ``port_fd``, switching it off with ``off``.

    Raises:
        PulseGuardError: the child did not report READY within ``start_timeout_s``.
    """

    def __init__(self, port_fd: int, off: bytes, *, start_timeout_s: float = 10.0) -> None:
        ours, theirs = socket.socketpair()
        self._sock = ours
        self._buf = b""
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-I", "-S", os.path.abspath(__file__), str(port_fd), str(theirs.fileno()),
                 off.hex()],
                pass_fds=(port_fd, theirs.fileno()), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                start_new_session=True)
        finally:
            theirs.close()
        try:
            self._expect(READY, start_timeout_s)
        except BaseException:
            self.close()
            raise

    @property
    def pid(self) -> int:
        return self._proc.pid

    def arm(self, deadline_s: float, timeout_s: float = 2.0) -> None:
        """Tell the guard a pulse starts now and must be over within ``deadline_s``; waits for ARMED.

        Raises:
            PulseGuardError: the guard did not confirm within ``timeout_s``.
        """
        self._send(f"ARM {max(1, round(deadline_s * 1000))}")
        self._expect(ARMED, timeout_s)

    def disarm(self) -> bool:
        """The pulse is over. Returns whether the guard had to cut it (its deadline passed first)."""
        with contextlib.suppress(PulseGuardError):
            self._send("DISARM")
        return EXPIRED in self._drain()

    def alive(self) -> bool:
        return self._proc.poll() is None

    def close(self, timeout_s: float = 2.0) -> None:
        """Hang up cleanly and wait for the guard to exit, so that nothing it writes can ever reach a port
        that someone else has opened since. The caller has switched the relay OFF itself."""
        with contextlib.suppress(OSError):
            self._sock.sendall(BYE + b"\n")
        with contextlib.suppress(OSError):
            self._sock.close()
        try:
            self._proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=timeout_s)

    def _send(self, line: str) -> None:
        try:
            self._sock.sendall(line.encode("ascii") + b"\n")
        except OSError as exc:
            raise PulseGuardError(f"the pulse guard (pid {self._proc.pid}) is gone: {exc}") from exc

    def _drain(self) -> bytes:
        """Whatever the guard has said and not been read yet."""
        readable, _, _ = select.select([self._sock], [], [], 0)
        if readable:
            with contextlib.suppress(OSError):
                self._buf += self._sock.recv(4096)
        data, self._buf = self._buf, b""
        return data

    def _expect(self, word: bytes, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while word not in self._buf.split(b"\n"):
            remaining = deadline - time.monotonic()
            readable, _, _ = select.select([self._sock], [], [], max(0.0, remaining))
            if not readable:
                raise PulseGuardError(f"the pulse guard (pid {self._proc.pid}) did not answer "
                                      f"{word.decode()} within {timeout_s:.1f} s")
            data = self._sock.recv(4096)
            if not data:
                raise PulseGuardError(f"the pulse guard (pid {self._proc.pid}) exited "
                                      f"(code {self._proc.poll()})")
            self._buf += data
        lines = self._buf.split(b"\n")
        i = lines.index(word)
        self._buf = b"\n".join(lines[i + 1:])


def _guard(port_fd: int, control_fd: int, off: bytes) -> int:
    """The child: watch the socket and the deadline, send OFF when the host cannot."""

    def switch_off() -> None:
        with contextlib.suppress(OSError):
            os.write(port_fd, off)

    def on_terminate(signum: int, frame: object) -> None:
        switch_off()
        os._exit(0)

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, on_terminate)
    sock = socket.socket(fileno=control_fd)
    sock.sendall(READY + b"\n")
    deadline: float | None = None
    buf = b""
    while True:
        wait = None if deadline is None else max(0.0, deadline - time.monotonic())
        readable, _, _ = select.select([sock], [], [], wait)
        if not readable:  # the pulse's deadline passed and the host said nothing
            switch_off()
            deadline = None
            with contextlib.suppress(OSError):
                sock.sendall(EXPIRED + b"\n")
            continue
        try:
            data = sock.recv(4096)
        except OSError:
            data = b""
        if not data:  # the host died (a clean hang-up says BYE first)
            switch_off()
            return 0
        buf += data
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            words = line.split()
            if len(words) == 2 and words[0] == b"ARM" and words[1].isdigit():
                deadline = time.monotonic() + int(words[1]) / 1000.0
                sock.sendall(ARMED + b"\n")
            elif words == [b"DISARM"]:
                deadline = None
            elif words == [BYE]:
                return 0


if __name__ == "__main__":
    sys.exit(_guard(int(sys.argv[1]), int(sys.argv[2]), bytes.fromhex(sys.argv[3])))
