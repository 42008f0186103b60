"""The fake UR controller: the robot model behind RTDE, the dashboard, the script port and a fault port.

Ports are those of a real controller (RTDE 30004, dashboard 29999, script 30003) on one loopback
address, plus a line-based fault-injection port (default 30099) that a real controller does not have.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Callable

import numpy as np

from drivers.ur_codes import EMERGENCY_SAFETY_MODES, RuntimeState
from mocks.ur_controller.model import RobotModel
from mocks.ur_controller.program import ControlProgram
from mocks.ur_controller.rtde_server import InputOwnership, RtdeSession, version_tuple
from mocks.ur_controller.tcp import Listener

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT, DEFAULT_CONTROL_PORT = 30004, 29999, 30003, 30099
PROGRAM_START_DELAY_S = 0.02
PROGRAM_STOP_DECEL_MM_S2 = 3000.0  # wall-clock delay between receiving a script and reporting it PLAYING


class FakeController:
    """Owns the model, the listeners and the running control program."""

    def __init__(self, host: str, model: RobotModel, control_port: int = DEFAULT_CONTROL_PORT) -> None:
        self.host, self.model, self.control_port = host, model, control_port
        self._inputs = InputOwnership()
        self._version = version_tuple(model.config.polyscope_version)
        self._last_script: str | None = None
        self._program: ControlProgram | None = None
        self._program_lock = threading.Lock()
        self.stopped = threading.Event()
        self._offline_until = 0.0
        self._dashboard_offline_until = 0.0
        self._listeners: list[Listener] = []

    # ----- lifecycle ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Bind every port (raises OSError if one is taken, closing what was bound) and start serving."""
        specs: list[tuple[int, Callable[[socket.socket], None], str]] = [
            (RTDE_PORT, self._serve_rtde, "rtde"),
            (DASHBOARD_PORT, self._serve_dashboard, "dashboard"),
            (SCRIPT_PORT, self._serve_script, "script"),
            (self.control_port, self._serve_control, "control"),
        ]
        try:
            for port, handler, name in specs:
                self._listeners.append(Listener(self.host, port, handler, name))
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

    # ----- programs ------------------------------------------------------------------------------------
    def run_script(self, script: str) -> None:
        """A new script replaces the running one; it starts only if the arm may move."""
        self._last_script = script
        self.stop_program()
        if not self.model.ready_for_motion():
            with self.model.lock:
                self.model.log.append("script received but not started: arm not RUNNING/NORMAL")
            return
        time.sleep(PROGRAM_START_DELAY_S)
        with self._program_lock:
            self._program = ControlProgram(self.model, script)
            self._program.start()

    def stop_program(self) -> None:
        with self._program_lock:
            program, self._program = self._program, None
        with self.model.lock:
            self.model.program_generation += 1
            self.model.runtime_state = RuntimeState.STOPPED
        self.model.stop_motion(PROGRAM_STOP_DECEL_MM_S2)  # a stopped program stops the arm
        if program is not None and program is not threading.current_thread():
            program.join(timeout=1.0)

    # ----- RTDE and script port --------------------------------------------------------------------------
    def _serve_rtde(self, sock: socket.socket) -> None:
        if time.monotonic() < self._offline_until:
            return
        RtdeSession(sock, self.model, self._inputs, self._version).serve()

    def _serve_script(self, sock: socket.socket) -> None:
        """Collect ``def name(): ... end`` programs from the stream (the client keeps the socket open)."""
        if time.monotonic() < self._offline_until:
            return
        buf = ""
        while True:
            data = sock.recv(65536)
            if not data:
                return
            buf += data.decode("utf-8", "replace")
            while True:
                stripped = buf.lstrip()
                if not stripped:
                    buf = ""
                    break
                if stripped.startswith(("def ", "sec ")):
                    end = stripped.find("\nend\n")
                    if end < 0:
                        break
                    script, buf = stripped[: end + 5], stripped[end + 5 :]
                    self.run_script(script)
                else:
                    line, sep, rest = stripped.partition("\n")
                    if not sep:
                        break
                    buf = rest
                    with self.model.lock:
                        self.model.log.append(f"script line ignored: {line[:60]}")

    # ----- dashboard -----------------------------------------------------------------------------------
    def _serve_dashboard(self, sock: socket.socket) -> None:
        if time.monotonic() < max(self._offline_until, self._dashboard_offline_until):
            return
        sock.sendall(b"Connected: Universal Robots Dashboard Server\n")
        reader = sock.makefile("r", encoding="utf-8", newline="\n")
        for raw in reader:
            command = raw.strip()
            reply = self._dashboard_reply(command)
            sock.sendall((reply + "\n").encode())
            if command == "quit":
                return

    def _dashboard_reply(self, command: str) -> str:
        m = self.model
        c = command.lower()
        if c == "robotmode":
            m.ready_for_motion()  # advances pending mode changes
            return f"Robotmode: {m.robot_mode.name}"
        if c == "safetystatus":
            return f"Safetystatus: {m.safety_mode.name}"
        if c == "safetymode":
            return f"Safetymode: {m.safety_mode.name}"
        if c == "programstate":
            state = "PLAYING" if m.runtime_state == RuntimeState.PLAYING else "STOPPED"
            return f"{state} rtde_control"
        if c == "running":
            return f"Program running: {str(m.runtime_state == RuntimeState.PLAYING).lower()}"
        if c == "polyscopeversion":
            return f"URSoftware {m.config.polyscope_version} (Dec 01 2026)"
        if c == "get serial number":
            return m.config.serial_number
        if c == "get robot model":
            return "UR10"
        if c == "is in remote control":
            return str(m.config.remote_control).lower()
        if c == "power on":
            return m.power_on()
        if c == "power off":
            self.stop_program()
            return m.power_off()
        if c == "brake release":
            return m.brake_release()
        if c == "unlock protective stop":
            return m.unlock_protective_stop()[1]
        if c == "close popup":
            return "closing popup"
        if c == "close safety popup":
            return "closing safety popup"
        if c == "restart safety":
            return "Restarting safety"
        if c == "play":
            if self._last_script is None or not m.ready_for_motion():
                return "Failed to execute: play"
            threading.Thread(target=self.run_script, args=(self._last_script,), daemon=True).start()
            return "Starting program"
        if c == "stop":
            self.stop_program()
            return "Stopped"
        if c == "pause":
            self.stop_program()
            return "Pausing program"
        if c == "get loaded program":
            return "No program loaded"
        if c == "isprogramsaved":
            return "true rtde_control"
        if c.startswith(("popup ", "addtolog ")):
            return "showing popup" if c.startswith("popup") else "Added log message"
        if c == "quit":
            return "Disconnected"
        return f"could not understand: '{command}'"

    # ----- fault port -----------------------------------------------------------------------------------
    def _serve_control(self, sock: socket.socket) -> None:
        reader = sock.makefile("r", encoding="utf-8", newline="\n")
        for raw in reader:
            line = raw.strip()
            if not line:
                continue
            try:
                reply = self._control_reply(line)
            except (ValueError, RuntimeError) as exc:
                reply = f"error: {exc}"
            sock.sendall((reply + "\n").encode())
            if line == "shutdown":
                threading.Thread(target=self.shutdown, daemon=True).start()
                return

    def _control_reply(self, line: str) -> str:
        words = line.split()
        m = self.model
        match words:
            case ["state"]:
                state = m.state()
                state["connections"] = {lst.name: lst.connection_count() for lst in self._listeners
                                        if lst.name != "control"}
                return json.dumps(state)
            case ["fault", "protective_stop"]:
                m.protective_stop("injected by the fault port")
            case ["fault", "estop"]:
                m.emergency_stop()
            case ["clear", "estop"]:
                if not m.clear_emergency_stop():
                    raise ValueError("the arm is not emergency-stopped")
            case ["fault", "stall_stream", seconds]:
                m.stall_until = time.monotonic() + float(seconds)
            case ["fault", "drop"]:
                return f"ok dropped {self.drop_connections()}"
            case ["fault", "offline", seconds]:
                self._offline_until = time.monotonic() + float(seconds)
                return f"ok dropped {self.drop_connections()}"
            case ["fault", "dashboard_offline", seconds]:
                self._dashboard_offline_until = time.monotonic() + float(seconds)
                return f"ok dropped {self.drop_connections('dashboard')}"
            case ["teach_push", dx, dy, dz]:
                if not m.hand_guide(np.array([float(dx), float(dy), float(dz)])):
                    raise ValueError("the arm is not in teach mode (or is moving)")
            case ["shutdown"]:
                pass
            case _:
                raise ValueError(f"unknown command {line!r}; try: state, fault protective_stop|estop|drop|"
                                 "stall_stream <s>|offline <s>|dashboard_offline <s>, clear estop, teach_push <dx> <dy> <dz>, shutdown")
        return "ok"

    def emergency_stopped(self) -> bool:
        return self.model.safety_mode in EMERGENCY_SAFETY_MODES
