"""The fake UR controller: the robot model behind RTDE, the dashboard, the real-time port and a fault port.

Ports are those of a real controller (RTDE 30004, dashboard 29999, real-time/script 30003) on one
address, plus a line-based fault-injection port (default 30099) that a real controller does not have.

The fake serves loopback addresses only unless told ``allow_remote``: it is unauthenticated and
anyone who reaches it can "move" it. Its fault port binds a loopback address always.
"""

from __future__ import annotations

import ipaddress
import socket
import threading
import time
from collections.abc import Callable

from drivers.ur_codes import RuntimeState
from mocks.ur_controller.dashboard import serve_dashboard
from mocks.ur_controller.fault_port import serve_fault_port
from mocks.ur_controller.model import RobotModel
from mocks.ur_controller.program import ControlProgram, ScriptError
from mocks.ur_controller.rtde_server import InputOwnership, RtdeSession, version_tuple
from mocks.ur_controller.script_port import serve_script_port
from mocks.ur_controller.tcp import Listener

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT, DEFAULT_CONTROL_PORT = 30004, 29999, 30003, 30099
PROGRAM_START_DELAY_S = 0.02  # wall-clock delay between receiving a script and reporting it PLAYING
PROGRAM_STOP_DECEL_MM_S2 = 3000.0
#: Input registers a fieldbus adapter (PROFINET, EtherNet/IP) holds when ``fieldbus_registers`` is set.
FIELDBUS_REGISTERS = tuple(f"input_{kind}_register_{i}" for kind in ("int", "double") for i in range(24))


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an IPv4 address or a name) is a loopback address (127.0.0.0/8).

    Raises:
        ValueError: the name does not resolve.
    """
    try:
        address = socket.gethostbyname(host)
    except OSError as exc:
        raise ValueError(f"cannot resolve {host!r}: {exc}") from exc
    return ipaddress.ip_address(address).is_loopback


def check_bind_host(host: str, allow_remote: bool) -> None:
    """Refuse a non-loopback address for the robot ports unless ``allow_remote``.

    Raises:
        ValueError: ``host`` is not loopback and remote serving was not allowed.
    """
    if not allow_remote and not is_loopback(host):
        raise ValueError(f"refusing to serve on {host!r}: the fake controller is unauthenticated; use a loopback "
                         "address (127.0.0.x) or pass --allow-remote to expose it on a network")


def control_host_for(host: str) -> str:
    """The address of the fault port: ``host`` itself if loopback (so fakes on 127.0.0.2, .3 … coexist),
    else 127.0.0.1. Never a network address."""
    return host if is_loopback(host) else "127.0.0.1"


class FakeController:
    """Owns the model, the listeners and the running control program.

    ``fieldbus_registers``: input registers 0..23 are held by a (simulated) fieldbus, so only a client
    using the upper range (24..47) can set up its inputs.
    """

    def __init__(self, host: str, model: RobotModel, control_port: int = DEFAULT_CONTROL_PORT, *,
                 allow_remote: bool = False, fieldbus_registers: bool = False) -> None:
        check_bind_host(host, allow_remote)
        self.host, self.model, self.control_port = host, model, control_port
        self.control_host = control_host_for(host)
        self._inputs = InputOwnership()
        if fieldbus_registers:
            self._inputs.reserve(FIELDBUS_REGISTERS, "a fieldbus adapter")
        self.version = version_tuple(model.config.polyscope_version)
        self.last_script: str | None = None
        self._program: ControlProgram | None = None
        self._program_lock = threading.Lock()
        self.stopped = threading.Event()
        self.offline_until = 0.0
        self.dashboard_offline_until = 0.0
        self.compile_errors_pending = 0
        self._listeners: list[Listener] = []

    # ----- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Bind every port (raises OSError if one is taken, closing what was bound) and start serving."""
        specs: list[tuple[str, int, Callable[[socket.socket], None], str]] = [
            (self.host, RTDE_PORT, self._serve_rtde, "rtde"),
            (self.host, DASHBOARD_PORT, self._serve_dashboard, "dashboard"),
            (self.host, SCRIPT_PORT, self._serve_script, "script"),
            (self.control_host, self.control_port, lambda sock: serve_fault_port(self, sock), "control"),
        ]
        try:
            for host, port, handler, name in specs:
                self._listeners.append(Listener(host, port, handler, name))
        except OSError:
            for listener in self._listeners:
                listener.close()
            raise
        for listener in self._listeners:
            listener.start()

    def shutdown(self) -> None:
        for listener in self._listeners:
            listener.close()
        self.model.power_off()
        self.stopped.set()

    def drop_connections(self, only: str | None = None) -> int:
        """Close every client connection except the fault port's (the listeners keep accepting).

        ``only`` names one listener ("rtde", "dashboard", "script") to drop alone.
        """
        return sum(lst.drop_all() for lst in self._listeners
                   if lst.name != "control" and (only is None or lst.name == only))

    def connection_counts(self) -> dict[str, int]:
        return {lst.name: lst.connection_count() for lst in self._listeners if lst.name != "control"}

    def register_offset(self) -> int | None:
        """The register offset of the running control program (0, or 24 for the upper range), if any."""
        with self._program_lock:
            return None if self._program is None else self._program.offset

    # ----- programs ------------------------------------------------------------------------------------
    def run_script(self, script: str) -> None:
        """A new main program replaces the running one; it starts only if it compiles and the arm may move."""
        self.last_script = script
        self.stop_program()
        model = self.model
        if self.compile_errors_pending > 0:
            self.compile_errors_pending -= 1
            self._refuse("compile error (injected by the fault port); the program did not start")
            return
        if not model.ready_for_motion():
            with model.lock:
                model.log.append("script received but not started: arm not RUNNING with safety NORMAL/REDUCED")
            return
        time.sleep(PROGRAM_START_DELAY_S)
        try:
            program = ControlProgram(model, script)
        except ScriptError as exc:
            self._refuse(f"{exc}; the program did not start")
            return
        with model.lock:
            model.runtime_error = None
        with self._program_lock:
            self._program = program
            program.start()

    def _refuse(self, error: str) -> None:
        with self.model.lock:
            self.model.runtime_error = error
            self.model.log.append(f"runtime error: {error}")

    def stop_program(self) -> None:
        with self._program_lock:
            program, self._program = self._program, None
        with self.model.lock:
            self.model.program_generation += 1
            self.model.runtime_state = RuntimeState.STOPPED
        self.model.stop_motion(PROGRAM_STOP_DECEL_MM_S2)  # a stopped program stops the arm
        if program is not None and program is not threading.current_thread():
            program.join(timeout=1.0)

    # ----- the robot ports -------------------------------------------------------------------------------
    def _offline(self) -> bool:
        return time.monotonic() < self.offline_until

    def _serve_rtde(self, sock: socket.socket) -> None:
        if not self._offline():
            RtdeSession(sock, self.model, self._inputs, self.version).serve()

    def _serve_script(self, sock: socket.socket) -> None:
        if not self._offline():
            serve_script_port(self, sock)

    def _serve_dashboard(self, sock: socket.socket) -> None:
        if time.monotonic() < max(self.offline_until, self.dashboard_offline_until):
            return
        serve_dashboard(self, sock)
