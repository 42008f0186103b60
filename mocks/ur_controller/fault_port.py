"""The fake's fault-injection port: one command line in, one answer line out (``ok``, JSON or ``error:``).

A real controller has no such port. It is unauthenticated, so it always binds a loopback address
(see ``controller.control_host_for``), whatever address the robot ports serve on.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from calibration.transforms import rotation_angle_deg
from mocks.ur_controller import safety

if TYPE_CHECKING:
    from mocks.ur_controller.controller import FakeController

USAGE = ("state, fault protective_stop|estop [system]|safety <STATUS>|drop|stall_stream <s>|offline <s>|"
         "dashboard_offline <s>|compile_error [n], clear estop|safety, mode local|remote, "
         "teach_push <dx> <dy> <dz>, shutdown")


def serve_fault_port(controller: FakeController, sock: socket.socket) -> None:
    reader = sock.makefile("r", encoding="utf-8", newline="\n")
    for raw in reader:
        line = raw.strip()
        if not line:
            continue
        try:
            reply = fault_reply(controller, line)
        except (ValueError, RuntimeError) as exc:
            reply = f"error: {exc}"
        sock.sendall((reply + "\n").encode())
        if line == "shutdown":
            threading.Thread(target=controller.shutdown, daemon=True).start()
            return


def fault_reply(controller: FakeController, line: str) -> str:
    """Carry out one fault-port command and return its answer.

    Raises:
        ValueError: an unknown command or argument, or one that does not apply now.
    """
    m = controller.model
    match line.split():
        case ["state"]:
            state = describe(controller)
            return json.dumps(state)
        case ["fault", "protective_stop"]:
            m.protective_stop("injected by the fault port")
        case ["fault", "estop"]:
            m.emergency_stop()
        case ["fault", "estop", "system"]:
            m.emergency_stop(system=True)
        case ["fault", "safety", name]:
            m.enter_safety(safety.parse_status(name), "injected by the fault port")
        case ["clear", "estop"]:
            if not m.clear_emergency_stop():
                raise ValueError("the arm is not emergency-stopped")
        case ["clear", "safety"]:
            if not m.clear_safety(safety.CLEAR_SAFETY):
                status = m.safety_status
                how = safety.rule(status).cleared_by or "nothing to clear"
                raise ValueError(f"safety status {status.name} is not cleared this way ({how})")
        case ["fault", "stall_stream", seconds]:
            m.stall_until = time.monotonic() + float(seconds)
        case ["fault", "drop"]:
            return f"ok dropped {controller.drop_connections()}"
        case ["fault", "offline", seconds]:
            controller.offline_until = time.monotonic() + float(seconds)
            return f"ok dropped {controller.drop_connections()}"
        case ["fault", "dashboard_offline", seconds]:
            controller.dashboard_offline_until = time.monotonic() + float(seconds)
            return f"ok dropped {controller.drop_connections('dashboard')}"
        case ["fault", "compile_error", *count]:
            controller.compile_errors_pending = int(count[0]) if count else 1
        case ["mode", "local" | "remote" as mode]:
            with m.lock:
                m.remote_control = mode == "remote"
                m.log.append(f"control mode: {mode}")
        case ["teach_push", dx, dy, dz]:
            if not m.hand_guide(np.array([float(dx), float(dy), float(dz)])):
                raise ValueError("the arm is not in teach mode (or is moving)")
        case ["shutdown"]:
            pass
        case _:
            raise ValueError(f"unknown command {line!r}; try: {USAGE}")
    return "ok"


def describe(controller: FakeController) -> dict[str, Any]:
    """The fake's own view for ``state`` (mm and degrees, the project's units), JSON-friendly.

    ``T_base_tcp`` is the commanded pose (exact); ``actual_T_base_tcp`` what the arm reports, without the
    per-sample jitter.
    """
    m = controller.model
    flange, tcp, actual = m.poses()
    with m.lock:
        return {
            "time_s": m.now(),
            "robot_mode": m.robot_mode.name,
            "safety_mode": m.safety_mode.name,
            "safety_status": m.safety_status.name,
            "runtime_state": m.runtime_state.name,
            "runtime_error": m.runtime_error,
            "remote_control": m.remote_control,
            "teach_mode": m.teach_mode,
            "moving": m.moving(),
            "T_base_flange": flange.tolist(),
            "T_base_tcp": tcp.tolist(),
            "actual_T_base_tcp": actual.tolist(),
            "T_flange_tcp": m.T_flange_tcp.tolist(),
            "tcp_mm": tcp[:3, 3].tolist(),
            "tcp_tilt_deg": rotation_angle_deg(np.eye(3), tcp[:3, :3]),
            "reach_mm": m.config.reach.reach_mm,
            "stalled": time.monotonic() < m.stall_until,
            "commands": {str(k): v for k, v in sorted(m.command_counts.items())},
            "log": list(m.log)[-20:],
            "connections": controller.connection_counts(),
            "register_offset": controller.register_offset(),
            "contact": m.contact_state(),
        }


__all__ = ["USAGE", "describe", "fault_reply", "serve_fault_port"]
