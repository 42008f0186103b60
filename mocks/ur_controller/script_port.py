"""The fake's real-time port (30003): it streams state packets and receives URScript programs.

Programs arrive as text: ``def name(): ... end`` (a main program, which replaces the running one),
``sec name(): ... end`` (a secondary program, which runs beside it) or single statements (each a
one-line main program). The fake runs only ur_rtde's control script; everything else is reported,
never silently dropped: the fake logs it, records it as the program's ``runtime_error`` (the popup a
real controller shows), and a main program or statement it cannot run stops the running program, as
a real controller's new program would. In Local control the controller takes no programs from the
network at all.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from typing import TYPE_CHECKING

from mocks.ur_controller.realtime import pack_packet, stream_rate_hz

if TYPE_CHECKING:
    from mocks.ur_controller.controller import FakeController


class ScriptConnection:
    """One client on the real-time port: a streaming thread, and the receiving loop in ``serve``."""

    def __init__(self, controller: FakeController, sock: socket.socket) -> None:
        self._controller = controller
        self._sock = sock
        self._closed = threading.Event()
        major = controller.version[0]
        self._major = major
        self._period_s = 1.0 / stream_rate_hz(major)

    def serve(self) -> None:
        streamer = threading.Thread(target=self._stream, name="ur-fake-realtime", daemon=True)
        streamer.start()
        try:
            self._receive()
        finally:
            self._closed.set()
            streamer.join(timeout=1.0)

    # ----- streaming ------------------------------------------------------------------------------------
    def _stream(self) -> None:
        """Send a packet every cycle; while the client does not read, drop new ones (never block, never
        send half a packet and then another)."""
        pending = b""
        last_stamp = float("-inf")
        next_send = time.monotonic()
        while not self._closed.wait(max(0.0, next_send - time.monotonic())):
            next_send += self._period_s
            if next_send < time.monotonic() - self._period_s:
                next_send = time.monotonic() + self._period_s  # fell behind: do not burst
            if not pending:
                snapshot = self._controller.model.snapshot()
                stamp = float(snapshot.get("timestamp", 0.0))
                if stamp <= last_stamp:
                    continue  # the controller has not run a cycle since: a real one streams each cycle once
                last_stamp = stamp
                pending = pack_packet(snapshot, self._major)
            try:
                sent = self._sock.send(pending, socket.MSG_DONTWAIT)
            except BlockingIOError:
                continue
            except OSError:
                return
            pending = pending[sent:]

    # ----- programs -----------------------------------------------------------------------------------
    def _receive(self) -> None:
        buf = ""
        while True:
            try:
                data = self._sock.recv(65536)
            except OSError:
                return
            if not data:
                return
            buf += data.decode("utf-8", "replace")
            buf = self._take_programs(buf)

    def _take_programs(self, buf: str) -> str:
        """Hand every complete program or statement in ``buf`` on; returns what is left (incomplete)."""
        while True:
            stripped = buf.lstrip()
            if not stripped:
                return ""
            if stripped.startswith(("def ", "sec ")):
                end = stripped.find("\nend\n")
                if end < 0:
                    return stripped
                script, buf = stripped[: end + 5], stripped[end + 5 :]
                self._program(script)
            else:
                line, sep, rest = stripped.partition("\n")
                if not sep:
                    return stripped
                buf = rest
                self._statement(line.strip())

    def _program(self, script: str) -> None:
        controller, model = self._controller, self._controller.model
        if not model.remote_control:
            with model.lock:
                model.log.append("program refused: the controller is in Local control")
            return
        if script.startswith("sec "):
            name = script.split("\n", 1)[0][:60]
            with model.lock:
                model.runtime_error = f"secondary program {name!r} not simulated"
                model.log.append(f"runtime error: secondary program {name!r} not simulated; it did not run")
            return
        controller.run_script(script)

    def _statement(self, line: str) -> None:
        controller, model = self._controller, self._controller.model
        if not model.remote_control:
            with model.lock:
                model.log.append("statement refused: the controller is in Local control")
            return
        controller.stop_program()  # a new main program replaces the running one
        with model.lock:
            model.runtime_error = f"cannot interpret {line[:60]!r}"
            model.log.append(f"runtime error: cannot interpret the statement {line[:60]!r}; the program stopped")


def serve_script_port(controller: FakeController, sock: socket.socket) -> None:
    """Serve one connection on the real-time port until the client hangs up."""
    with contextlib.suppress(OSError):
        ScriptConnection(controller, sock).serve()
