"""The real-time interface's state packet: what a UR controller streams to every client on 30003.

A real controller sends one packet per control cycle (125 Hz on CB3, 500 Hz on e-Series) to every
connection on its real-time port, whether the client reads or not; ur_rtde uploads its script over
that same connection and ignores the stream. The layout follows UR's "Client Interfaces" tables:
a big-endian int32 total length, then big-endian doubles. CB3 (3.5 and later) sends 1108 bytes;
e-Series adds safety status and payload fields (1220 bytes). Fields the fake does not model are zero.
It is a plausible packet for a client that parses the stream, not a certified one.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from typing import Any

CB3_DOUBLES, E_SERIES_DOUBLES = 138, 152


def stream_rate_hz(major_version: int) -> float:
    """The control-cycle rate of a controller of this major software version."""
    return 125.0 if major_version <= 3 else 500.0


#: The packet after its length field: (RTDE name, element count), or (None, count) for zeros. The
#: e-Series appends ``_E_SERIES_TAIL``.
_LAYOUT: tuple[tuple[str | None, int], ...] = (
    ("timestamp", 1), ("target_q", 6), ("target_qd", 6), ("target_qdd", 6), ("target_current", 6),
    ("target_moment", 6), ("actual_q", 6), ("actual_qd", 6), ("actual_current", 6), ("joint_control_output", 6),
    ("actual_TCP_pose", 6), ("actual_TCP_speed", 6), ("actual_TCP_force", 6), ("target_TCP_pose", 6),
    ("target_TCP_speed", 6), ("actual_digital_input_bits", 1), ("joint_temperatures", 6),
    ("actual_execution_time", 1), (None, 1), ("robot_mode", 1), ("joint_mode", 6), ("safety_mode", 1),
    (None, 6), ("actual_tool_accelerometer", 3), (None, 6), ("speed_scaling", 1), ("actual_momentum", 1),
    (None, 2), ("actual_main_voltage", 1), ("actual_robot_voltage", 1), ("actual_robot_current", 1),
    ("actual_joint_voltage", 6), ("actual_digital_output_bits", 1), ("runtime_state", 1), (None, 6),
)
_E_SERIES_TAIL: tuple[tuple[str | None, int], ...] = (
    ("safety_status", 1), (None, 3), ("payload", 1), ("payload_cog", 3), ("payload_inertia", 6))
_PACKERS = {major: struct.Struct(f">i{n}d") for major, n in ((3, CB3_DOUBLES), (5, E_SERIES_DOUBLES))}


def pack_packet(values: Mapping[str, Any], major_version: int) -> bytes:
    """One real-time packet from an RTDE snapshot (UR units, as ``RobotModel.snapshot`` gives)."""
    layout = _LAYOUT if major_version <= 3 else _LAYOUT + _E_SERIES_TAIL
    packer = _PACKERS[3 if major_version <= 3 else 5]
    doubles: list[float] = []
    for name, n in layout:
        value = values.get(name) if name is not None else None
        if value is None:
            doubles.extend([0.0] * n)
        elif n == 1:
            doubles.append(value)
        else:
            doubles.extend(value)
    return packer.pack(packer.size, *doubles)


def unpack_packet(data: bytes) -> tuple[int, list[float]]:
    """``(length, doubles)`` of one packet (for tests and clients of the fake).

    Raises:
        ValueError: ``data`` is shorter than its length field says.
    """
    (length,) = struct.unpack_from(">i", data)
    if len(data) < length or (length - 4) % 8:
        raise ValueError(f"packet of {len(data)} bytes, length field {length}")
    return length, list(struct.unpack_from(f">{(length - 4) // 8}d", data, 4))
