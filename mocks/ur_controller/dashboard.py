"""The fake's dashboard server (29999): a welcome line, then one answer line per command line.

In Local control (the pendant's mode switch; ``is in remote control`` answers ``false``) a real
e-Series controller refuses every command that would start, stop or power anything from the network,
with the message below; queries still work. So does this fake.
"""

from __future__ import annotations

import socket
import threading
from typing import TYPE_CHECKING

from drivers.ur_codes import RuntimeState

if TYPE_CHECKING:
    from mocks.ur_controller.controller import FakeController

WELCOME = "Connected: Universal Robots Dashboard Server"
LOCAL_MODE_REFUSAL = ("Command is not allowed due to safety reasons, please switch robot to Remote Control mode "
                      "and reconnect to port 29999")
#: Commands a controller in Local control refuses (the rest are queries and popups).
REMOTE_ONLY = frozenset({"play", "stop", "pause", "power on", "power off", "brake release",
                         "unlock protective stop", "restart safety", "shutdown"})


def serve_dashboard(controller: FakeController, sock: socket.socket) -> None:
    """Serve one dashboard connection until the client hangs up or sends ``quit``."""
    sock.sendall((WELCOME + "\n").encode())
    reader = sock.makefile("r", encoding="utf-8", newline="\n")
    for raw in reader:
        command = raw.strip()
        sock.sendall((dashboard_reply(controller, command) + "\n").encode())
        if command == "quit":
            return


def dashboard_reply(controller: FakeController, command: str) -> str:
    """The answer of a dashboard server to one command line."""
    m = controller.model
    c = command.lower()
    if c in REMOTE_ONLY and not m.remote_control:
        with m.lock:
            m.log.append(f"dashboard {c!r} refused: local control")
        return LOCAL_MODE_REFUSAL
    if c == "robotmode":
        m.ready_for_motion()  # advances pending mode changes
        return f"Robotmode: {m.robot_mode.name}"
    if c == "safetystatus":
        return f"Safetystatus: {m.safety_status.name}"
    if c == "safetymode":
        return f"Safetymode: {m.safety_mode.name}"
    if c == "programstate":
        state = {RuntimeState.PLAYING: "PLAYING", RuntimeState.PAUSED: "PAUSED"}.get(m.runtime_state, "STOPPED")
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
        return str(m.remote_control).lower()
    if c == "power on":
        return m.power_on()
    if c == "power off":
        controller.stop_program()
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
        return m.restart_safety()
    if c == "play":
        if controller.last_script is None or not m.ready_for_motion():
            return "Failed to execute: play"
        threading.Thread(target=controller.run_script, args=(controller.last_script,), daemon=True).start()
        return "Starting program"
    if c == "stop":
        controller.stop_program()
        return "Stopped"
    if c == "pause":
        controller.stop_program()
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


__all__ = ["LOCAL_MODE_REFUSAL", "REMOTE_ONLY", "dashboard_reply", "serve_dashboard"]
