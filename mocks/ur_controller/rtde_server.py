"""The RTDE server (port 30004): handshake, output streaming and input packages, one thread per client.

The client reads exactly one reply per request and nothing unasked, so replies go out only in answer
to requests, and data only after the reply to ``S`` (start). Streaming keeps its own wall-clock
schedule at the requested frequency; it is withheld only while a ``stall_stream`` fault is active.

As a real controller, it accepts only what it can serve: protocol version 2 (the framing it speaks;
version 1 differs), and an output frequency up to the controller's cycle rate: 125 Hz on a CB3
(software major version 3 or less), 500 Hz on an e-Series. A refused output setup answers recipe id 0,
``S`` then fails, and the connection is closed so the client sees it at once instead of waiting for
data that never comes.
"""

from __future__ import annotations

import contextlib
import select
import socket
import struct
import threading
import time

from mocks.ur_controller.model import RobotModel
from mocks.ur_controller.wire import (
    CONTROL_PACKAGE_PAUSE,
    CONTROL_PACKAGE_SETUP_INPUTS,
    CONTROL_PACKAGE_SETUP_OUTPUTS,
    CONTROL_PACKAGE_START,
    DATA_PACKAGE,
    GET_URCONTROL_VERSION,
    HEADER,
    REQUEST_PROTOCOL_VERSION,
    Recipe,
    input_type,
    output_type,
    packet,
    split_names,
)

SUPPORTED_PROTOCOL_VERSIONS = frozenset({2})


def max_frequency_hz(major_version: int) -> float:
    """The highest RTDE output rate of a controller of this major software version (its cycle rate)."""
    return 125.0 if major_version <= 3 else 500.0


class InputOwnership:
    """Which connection owns each input variable; a second owner gets ``IN_USE``, as on a real robot."""

    def __init__(self) -> None:
        self._owners: dict[str, socket.socket] = {}
        self._reserved: dict[str, str] = {}
        self._lock = threading.Lock()

    def reserve(self, names: tuple[str, ...], holder: str) -> None:
        """Hold ``names`` for good on behalf of ``holder`` (a fieldbus adapter configured on the robot)."""
        with self._lock:
            self._reserved.update(dict.fromkeys(names, holder))

    def claim(self, sock: socket.socket, names: list[str]) -> list[str]:
        """Claim ``names`` for ``sock``; returns the names held by another live connection or reserved
        (then none is claimed)."""
        with self._lock:
            busy = [n for n in names if n in self._reserved or (
                n in self._owners and self._owners[n] is not sock and _alive(self._owners[n]))]
            if not busy:
                for n in names:
                    self._owners[n] = sock
            return busy

    def release(self, sock: socket.socket) -> None:
        with self._lock:
            for n in [n for n, s in self._owners.items() if s is sock]:
                del self._owners[n]


def _alive(sock: socket.socket) -> bool:
    try:
        if sock.fileno() < 0:
            return False
        readable, _, _ = select.select([sock], [], [], 0)
        return not readable or sock.recv(1, socket.MSG_PEEK) != b""
    except OSError:
        return False


class RtdeSession:
    """One client connection."""

    def __init__(self, sock: socket.socket, model: RobotModel, inputs: InputOwnership,
                 version: tuple[int, int, int, int]) -> None:
        self.sock, self.model, self.inputs, self.version = sock, model, inputs, version
        self.outputs: Recipe | None = None
        self.period = 1 / 125.0
        self.input_recipes: dict[int, Recipe] = {}
        self.started = False
        self.refused = False  # the output setup was refused: the connection closes once start fails
        self._start_refused = False
        self._buf = bytearray()

    def serve(self) -> None:
        self.sock.settimeout(5.0)
        next_send = time.monotonic()
        try:
            while True:
                now = time.monotonic()
                wait = max(0.0, next_send - now) if self.started else 0.5
                readable, _, _ = select.select([self.sock], [], [], wait)
                if readable:
                    data = self.sock.recv(65536)
                    if not data:
                        return
                    self._buf += data
                    self._handle_packets()
                    if self.refused and self._start_refused:
                        return  # the client has read the failed start; now it sees the connection close
                if self.started and time.monotonic() >= next_send:
                    if time.monotonic() >= self.model.stall_until and self.outputs is not None:
                        self.sock.sendall(self.outputs.pack(self.model.snapshot()))
                    next_send += self.period
                    if next_send < time.monotonic() - self.period:
                        next_send = time.monotonic() + self.period  # fell behind: do not burst
        finally:
            self.inputs.release(self.sock)

    def _log(self, line: str) -> None:
        with self.model.lock:
            self.model.log.append(line)

    def _handle_packets(self) -> None:
        while len(self._buf) >= HEADER.size:
            size, kind = HEADER.unpack_from(self._buf)
            if size < HEADER.size:
                raise OSError(f"malformed RTDE header (size {size})")
            if len(self._buf) < size:
                return
            payload = bytes(self._buf[HEADER.size:size])
            del self._buf[:size]
            self._handle(kind, payload)

    def _handle(self, kind: int, payload: bytes) -> None:
        send = self.sock.sendall
        if kind == REQUEST_PROTOCOL_VERSION:
            (requested,) = struct.unpack_from(">H", payload) if len(payload) >= 2 else (0,)
            accepted = requested in SUPPORTED_PROTOCOL_VERSIONS
            if not accepted:
                self._log(f"RTDE protocol version {requested} refused")
            send(packet(kind, b"\x01" if accepted else b"\x00"))
        elif kind == GET_URCONTROL_VERSION:
            send(packet(kind, struct.pack(">IIII", *self.version)))
        elif kind == CONTROL_PACKAGE_SETUP_OUTPUTS:
            (frequency,) = struct.unpack_from(">d", payload)
            names = split_names(payload[8:])
            types = [output_type(n) or "NOT_FOUND" for n in names]
            limit = max_frequency_hz(self.version[0])
            if not 0 < frequency <= limit:
                self.refused = True
                self._log(f"RTDE output setup refused: {frequency:g} Hz is outside (0, {limit:g}] Hz "
                                      f"for software {'.'.join(map(str, self.version))}")
            elif "NOT_FOUND" not in types and names:
                self.outputs = Recipe.build(1, names, types)
                self.period = 1.0 / frequency
            send(packet(kind, bytes([1 if self.outputs else 0]) + ",".join(types).encode()))
        elif kind == CONTROL_PACKAGE_SETUP_INPUTS:
            names = split_names(payload)
            types = [input_type(n) or "NOT_FOUND" for n in names]
            if "NOT_FOUND" not in types:
                busy = set(self.inputs.claim(self.sock, names))
                types = ["IN_USE" if n in busy else t for n, t in zip(names, types, strict=True)]
            recipe_id = 0
            if "NOT_FOUND" not in types and "IN_USE" not in types:
                recipe_id = len(self.input_recipes) + 1
                self.input_recipes[recipe_id] = Recipe.build(recipe_id, names, types)
            send(packet(kind, bytes([recipe_id]) + ",".join(types).encode()))
        elif kind == CONTROL_PACKAGE_START:
            self.started = self.outputs is not None
            self._start_refused = not self.started
            send(packet(kind, b"\x01" if self.started else b"\x00"))
        elif kind == CONTROL_PACKAGE_PAUSE:
            self.started = False
            send(packet(kind, b"\x01"))
        elif kind == DATA_PACKAGE and payload:
            recipe = self.input_recipes.get(payload[0])
            if recipe is not None:
                with contextlib.suppress(ValueError):
                    self.model.write_inputs(recipe.unpack(payload))
        # Text messages and anything else from the client need no answer.


def version_tuple(polyscope_version: str) -> tuple[int, int, int, int]:
    """``"5.15.2.112"`` as the four numbers of the RTDE controller version."""
    parts = [int(p) for p in polyscope_version.split(".")]
    parts += [0] * (4 - len(parts))
    return parts[0], parts[1], parts[2], parts[3]
