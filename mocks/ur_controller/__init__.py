"""A fake Universal Robots controller that the unmodified ur_rtde client accepts.

Run it as its own process (the client's constructors hold the GIL while they block, so a fake in a
thread of the client's process deadlocks)::

    python -m mocks.ur_controller --host 127.0.0.2 --time-scale 20

or from Python with :func:`launch`, which spawns that process, waits for its ``READY`` line and
stops it on exit::

    with launch(time_scale=20, extra_args=controller_args(T_base_flange=T, reach_mm=1300)) as fake:
        arm = URArm(fake.host, ...)
        fake.fault("protective_stop")

See docs/ur-fake-controller.md for what it simulates and how it differs from a real controller.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import select
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from numpy.typing import ArrayLike

from drivers.ur_units import pose_to_ur
from mocks.ur_controller.controller import DASHBOARD_PORT, DEFAULT_CONTROL_PORT, RTDE_PORT, SCRIPT_PORT

_PROJECT_ROOT = Path(__file__).resolve().parents[2]
_ADDRESS_IN_USE = 98


class FakeControllerError(RuntimeError):
    """The fake controller could not be started, or its fault port refused a command."""


@dataclass
class FakeControllerProcess:
    """A running fake: its address, its fault port, and the subprocess behind them."""

    host: str
    control_port: int
    process: subprocess.Popen[str]
    stderr_log: Any = None  # a temporary file holding the fake's stderr (never a pipe: it could fill up)
    control_host: str = ""  # the fault port's (loopback) address; the robot ports' host when empty

    def command(self, line: str, timeout_s: float = 5.0) -> str:
        """Send one line to the fault port and return its one-line answer.

        Raises:
            FakeControllerError: the fake answered ``error: ...``.
            OSError: the fault port is unreachable.
        """
        with socket.create_connection((self.control_host or self.host, self.control_port), timeout=timeout_s) as sock:
            sock.sendall((line.strip() + "\n").encode())
            reply = sock.makefile("r", encoding="utf-8").readline().strip()
        if reply.startswith("error:"):
            raise FakeControllerError(reply)
        return reply

    def fault(self, name: str, *args: object) -> str:
        """Inject a fault: ``protective_stop``, ``estop [system]``, ``safety <STATUS>``, ``drop``,
        ``stall_stream <s>``, ``offline <s>``, ``dashboard_offline <s>``, ``compile_error [n]``
        (see docs/ur-fake-controller.md)."""
        return self.command(" ".join(["fault", name, *map(str, args)]))

    def clear_estop(self) -> str:
        return self.command("clear estop")

    def state(self) -> dict[str, Any]:
        """The fake's own view (mm, degrees): modes, poses, TCP offset, command counts, recent log."""
        result: dict[str, Any] = json.loads(self.command("state"))
        return result

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the fake to shut down; kill it if it does not exit in time."""
        if self.process.poll() is None:
            with contextlib.suppress(OSError, FakeControllerError):
                self.command("shutdown", timeout_s=1.0)
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=timeout_s)
        for stream in (self.process.stdin, self.process.stdout):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()
        if self.stderr_log is not None:
            self.stderr_log.close()

    def stderr_text(self) -> str:
        """What the fake wrote on stderr so far (tracebacks, if anything went wrong inside it)."""
        if self.stderr_log is None:
            return ""
        self.stderr_log.seek(0)
        return str(self.stderr_log.read().decode("utf-8", "replace"))


def _ports_free(host: str, ports: Sequence[int]) -> bool:
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host, port))
            except OSError:
                return False
    return True


def free_loopback_host(control_port: int = DEFAULT_CONTROL_PORT, rng: random.Random | None = None) -> str:
    """A 127.0.0.x address (x in 2..254) whose controller ports are all free right now.

    Raises:
        FakeControllerError: no such address was found.
    """
    rng = rng or random.Random()
    candidates = list(range(2, 255))
    rng.shuffle(candidates)
    for x in candidates[:60]:
        host = f"127.0.0.{x}"
        if _ports_free(host, (RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT, control_port)):
            return host
    raise FakeControllerError("no free 127.0.0.x address for a fake controller")


def controller_args(*, T_base_flange: ArrayLike | None = None, reach_mm: float | None = None,
                    shoulder_mm: Sequence[float] | None = None, start_mode: str | None = None,
                    contact_surface: str | os.PathLike[str] | None = None) -> list[str]:
    """Command-line flags for the fake's start pose (4x4, mm), reach sphere, robot mode and contact surface
    (a JSON file, see ``mocks.ur_controller.contact_surface.ContactSurface.write``)."""
    args: list[str] = []
    if contact_surface is not None:
        args += ["--contact-surface", os.fspath(contact_surface)]
    if T_base_flange is not None:
        x, y, z, rx, ry, rz = pose_to_ur(T_base_flange)
        args += ["--initial-pose", f"{x * 1000:.6f},{y * 1000:.6f},{z * 1000:.6f},{rx:.12f},{ry:.12f},{rz:.12f}"]
    if reach_mm is not None:
        args += ["--reach-mm", str(reach_mm)]
    if shoulder_mm is not None:
        args += ["--shoulder-mm", ",".join(str(float(v)) for v in shoulder_mm)]
    if start_mode is not None:
        args += ["--start-mode", start_mode]
    return args


def spawn(host: str | None = None, *, time_scale: float = 1.0, control_port: int = DEFAULT_CONTROL_PORT,
          extra_args: Sequence[str] = (), ready_timeout_s: float = 15.0) -> FakeControllerProcess:
    """Start ``python -m mocks.ur_controller`` and return once it prints ``READY``.

    With ``host=None`` a free loopback address is picked (and another tried if it is taken meanwhile).
    ``extra_args`` are more command-line flags (see :func:`controller_args`). The caller must call
    ``.stop()``; prefer :func:`launch`, which does.

    Raises:
        FakeControllerError: the fake exited or did not become ready within ``ready_timeout_s``.
    """
    attempts = 1 if host is not None else 5
    last_error = ""
    for _ in range(attempts):
        address = host or free_loopback_host(control_port)
        cmd = [sys.executable, "-m", "mocks.ur_controller", "--host", address, "--time-scale", str(time_scale),
               "--control-port", str(control_port), "--exit-with-parent", *extra_args]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(_PROJECT_ROOT), env.get("PYTHONPATH")]))
        stderr_log = tempfile.TemporaryFile()  # noqa: SIM115 - lives as long as the process; closed by stop()
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr_log, text=True,
                                env=env, cwd=_PROJECT_ROOT)
        fake = FakeControllerProcess(address, control_port, proc, stderr_log)
        line = _read_ready_line(proc, ready_timeout_s)
        if line.startswith("READY"):
            fields = dict(word.split("=", 1) for word in line.split()[2:] if "=" in word)
            fake.control_host = fields.get("control_host", address)
            return fake
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=2.0)
        code = proc.poll()
        detail = fake.stderr_text().strip()[-500:]
        fake.stop()
        last_error = f"fake controller on {address} did not start (exit {code}): {line or detail or 'timeout'}"
        if code != _ADDRESS_IN_USE:
            break
    raise FakeControllerError(last_error)


def _read_ready_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        readable, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if readable:
            line = proc.stdout.readline()
            return line.strip()  # "" when stdout closed: the process is gone
    proc.kill()
    return ""


@contextlib.contextmanager
def launch(host: str | None = None, *, time_scale: float = 1.0, control_port: int = DEFAULT_CONTROL_PORT,
           extra_args: Sequence[str] = (), ready_timeout_s: float = 15.0) -> Iterator[FakeControllerProcess]:
    """Run a fake controller process for the duration of a ``with`` block (see :func:`spawn`)."""
    fake = spawn(host, time_scale=time_scale, control_port=control_port, extra_args=extra_args,
                 ready_timeout_s=ready_timeout_s)
    try:
        yield fake
    finally:
        fake.stop()


__all__ = ["FakeControllerError", "FakeControllerProcess", "controller_args", "free_loopback_host", "launch",
           "spawn"]
