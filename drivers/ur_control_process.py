"""ur_rtde's ``RTDEControlInterface`` in a child process of its own, behind a small request pipe.

Why a process: the control interface reconnects by itself from its receive thread when its stream
dies, and destroying it while that reconnect runs is a use-after-free (``disconnect()`` joins the new
thread, not the one still inside ``reconnect()``); we saw it segfault the caller. Its blocking calls
also hold the GIL (constructors wait up to 5 s for the script). In a child process, a call that hangs
gets a deadline, and a wedged or crashed interface is killed and replaced without touching the
caller's memory.

Protocol: JSON lines over a socketpair (the child's stdout is left to ur_rtde's chatter). Each request
``{"call": name, "args": [...]}`` gets ``{"ok": true, "value": ...}`` or ``{"ok": false, "error": "..."}``.
Only the methods in ``ALLOWED_CALLS`` may be called.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import socket
import subprocess
import sys
import time
from typing import Any

ALLOWED_CALLS = frozenset({
    "moveL", "moveJ", "stopL", "stopJ", "setTcp", "getTCPOffset", "teachMode", "endTeachMode",
    "isProgramRunning", "isConnected", "reuploadScript", "isSteady", "stopScript", "disconnect",
    "getAsyncOperationProgress", "startContactDetection", "stopContactDetection", "readContactDetection",
})


#: ur_rtde's ``RTDEControlInterface.Flags`` values (fixed in its C++ API), so the parent needs no import.
FLAG_UPLOAD_SCRIPT, FLAG_UPPER_RANGE_REGISTERS = 0x01, 0x08


class ControlProcessError(Exception):
    """The control process failed; ``timeout`` tells a missed deadline from a dead process."""

    def __init__(self, message: str, *, timeout: bool = False, remote: bool = False) -> None:
        super().__init__(message)
        self.timeout = timeout
        self.remote = remote  # the interface itself raised (the process is fine)


class ControlProcess:
    """A running child that holds one ``RTDEControlInterface`` to ``host``."""

    def __init__(self, host: str, frequency_hz: float, start_timeout_s: float, flags: int = FLAG_UPLOAD_SCRIPT) -> None:
        """Start the child and build ``RTDEControlInterface(host, frequency_hz, flags)`` in it.

        ``flags`` are ur_rtde's ``RTDEControlInterface.Flags`` (an int bit mask).

        Raises:
            ControlProcessError: the interface could not be built within ``start_timeout_s``.
        """
        parent, child = socket.socketpair()
        self._sock = parent
        self._buf = b""
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "drivers.ur_control_process", "--fd", str(child.fileno())],
                pass_fds=(child.fileno(),), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL, cwd=os.getcwd(),
                env={**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [_project_root(),
                                                                             os.environ.get("PYTHONPATH")]))})
        finally:
            child.close()
        try:
            self.call("__init__", host, frequency_hz, flags, timeout_s=start_timeout_s)
        except BaseException:
            self.kill()
            raise

    def call(self, name: str, *args: Any, timeout_s: float = 10.0) -> Any:
        """Call ``name(*args)`` on the interface in the child; returns its result.

        Raises:
            ControlProcessError: the interface raised (``remote``), the deadline passed (``timeout``;
                the child is killed then), or the child died.
        """
        if self._proc.poll() is not None:
            raise ControlProcessError(f"control process exited (code {self._proc.returncode})")
        try:
            self._sock.sendall((json.dumps({"call": name, "args": list(args)}) + "\n").encode())
        except OSError as exc:
            raise ControlProcessError(f"control process unreachable: {exc}") from exc
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.kill()
                raise ControlProcessError(f"{name} did not answer within {timeout_s:.1f} s", timeout=True)
            readable, _, _ = select.select([self._sock], [], [], remaining)
            if readable:
                data = self._sock.recv(65536)
                if not data:
                    code = self._proc.wait(timeout=1.0)
                    raise ControlProcessError(f"control process died during {name} (code {code})")
                self._buf += data
        line, self._buf = self._buf.split(b"\n", 1)
        reply = json.loads(line)
        if not reply["ok"]:
            raise ControlProcessError(reply["error"], remote=True)
        return reply["value"]

    def alive(self) -> bool:
        return self._proc.poll() is None

    def close(self, timeout_s: float = 3.0) -> None:
        """Disconnect politely if possible, then make sure the child is gone."""
        if self.alive():
            with contextlib.suppress(ControlProcessError, OSError):
                self.call("disconnect", timeout_s=timeout_s)
        self.kill()

    def kill(self) -> None:
        with contextlib.suppress(OSError):
            self._sock.close()
        if self._proc.poll() is None:
            self._proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._proc.wait(timeout=5.0)


def _project_root() -> str:
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _serve(fd: int) -> int:
    """The child: build the interface on ``__init__``, then answer calls until the parent hangs up."""
    sock = socket.socket(fileno=fd)
    reader = sock.makefile("rb")
    control: Any = None
    for raw in reader:
        request = json.loads(raw)
        name, args = request["call"], request["args"]
        try:
            if name == "__init__":
                import rtde_control

                control = rtde_control.RTDEControlInterface(args[0], float(args[1]), int(args[2]))
                value: Any = True
            elif name in ALLOWED_CALLS and control is not None:
                value = getattr(control, name)(*args)
            else:
                raise ValueError(f"call {name!r} not allowed before __init__ or not in ALLOWED_CALLS")
            reply = {"ok": True, "value": value}
        except Exception as exc:  # every failure goes back to the parent
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        sock.sendall((json.dumps(reply) + "\n").encode())
        if name == "disconnect":
            break
    os._exit(0)  # skip the interface's destructor: it may race its own reconnect thread


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "--fd":
        sys.exit("usage: python -m drivers.ur_control_process --fd N")
    sys.exit(_serve(int(sys.argv[2])))
