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
from collections.abc import Mapping, Sequence
from typing import Any

CB3_DOUBLES, E_SERIES_DOUBLES = 138, 152


def stream_rate_hz(major_version: int) -> float:
    """The control-cycle rate of a controller of this major software version."""
    return 125.0 if major_version <= 3 else 500.0


def _vec(values: Mapping[str, Any], name: str, n: int = 6) -> list[float]:
    value = values.get(name)
    if value is None:
        return [0.0] * n
    items = list(value) if isinstance(value, Sequence) else [value]
    return [float(v) for v in items[:n]] + [0.0] * (n - len(items))


def pack_packet(values: Mapping[str, Any], major_version: int) -> bytes:
    """One real-time packet from an RTDE snapshot (UR units, as ``RobotModel.snapshot`` gives)."""
    v = values
    doubles: list[float] = [float(v.get("timestamp", 0.0))]
    for name in ("target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q",
                 "actual_qd", "actual_current", "joint_control_output", "actual_TCP_pose", "actual_TCP_speed",
                 "actual_TCP_force", "target_TCP_pose", "target_TCP_speed"):
        doubles += _vec(v, name)
    doubles.append(float(v.get("actual_digital_input_bits", 0)))
    doubles += _vec(v, "joint_temperatures")
    doubles += [float(v.get("actual_execution_time", 0.0)), 0.0]  # controller timer, test value
    doubles.append(float(v.get("robot_mode", 0)))
    doubles += _vec(v, "joint_mode")
    doubles.append(float(v.get("safety_mode", 0)))
    doubles += [0.0] * 6
    doubles += _vec(v, "actual_tool_accelerometer", 3)
    doubles += [0.0] * 6
    doubles += [float(v.get("speed_scaling", 1.0)), float(v.get("actual_momentum", 0.0)), 0.0, 0.0]
    doubles += [float(v.get("actual_main_voltage", 0.0)), float(v.get("actual_robot_voltage", 0.0)),
                float(v.get("actual_robot_current", 0.0))]
    doubles += _vec(v, "actual_joint_voltage")
    doubles += [float(v.get("actual_digital_output_bits", 0)), float(v.get("runtime_state", 0))]
    doubles += [0.0] * 6  # elbow position and velocity
    if major_version > 3:
        doubles += [float(v.get("safety_status", 0)), 0.0, 0.0, 0.0, float(v.get("payload", 0.0))]
        doubles += _vec(v, "payload_cog", 3) + _vec(v, "payload_inertia")
    expected = CB3_DOUBLES if major_version <= 3 else E_SERIES_DOUBLES
    assert len(doubles) == expected, len(doubles)
    body = struct.pack(f">{len(doubles)}d", *doubles)
    return struct.pack(">i", 4 + len(body)) + body


def unpack_packet(data: bytes) -> tuple[int, list[float]]:
    """``(length, doubles)`` of one packet (for tests and clients of the fake).

    Raises:
        ValueError: ``data`` is shorter than its length field says.
    """
    (length,) = struct.unpack_from(">i", data)
    if len(data) < length or (length - 4) % 8:
        raise ValueError(f"packet of {len(data)} bytes, length field {length}")
    return length, list(struct.unpack_from(f">{(length - 4) // 8}d", data, 4))
