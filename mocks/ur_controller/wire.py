"""RTDE wire format: packet framing, the variable type table, and recipe packing.

A packet is a 3-byte big-endian header (uint16 size including the header, uint8 type) and a payload.
Data packages carry a recipe id byte and the recipe's fields, big-endian, in recipe order. The ur_rtde
client unpacks outputs by its own type table (it ignores the types we announce), so the table below
must give each name the size that client expects.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import cast

HEADER = struct.Struct(">HB")

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")

# RTDE type name -> (struct code, element count)
_TYPE_LAYOUT: dict[str, tuple[str, int]] = {
    "BOOL": ("?", 1),
    "UINT8": ("B", 1),
    "UINT32": ("I", 1),
    "UINT64": ("Q", 1),
    "INT32": ("i", 1),
    "DOUBLE": ("d", 1),
    "VECTOR3D": ("d", 3),
    "VECTOR6D": ("d", 6),
    "VECTOR6INT32": ("i", 6),
    "VECTOR6UINT32": ("I", 6),
}

_OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D",
    "target_moment": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "actual_qdd": "VECTOR6D",
    "actual_current": "VECTOR6D",
    "actual_moment": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D",
    "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D",
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "ft_raw_wrench": "VECTOR6D",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
}

_INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "external_force_torque": "VECTOR6D",
}

_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPES = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}


def register_index(name: str) -> tuple[str, str, int] | None:
    """``("input", "int", 3)`` for ``input_int_register_3``; None for any other name."""
    m = _REGISTER.match(name)
    if m is None:
        return None
    direction, kind, index = m.group(1), m.group(2), int(m.group(3))
    valid = 64 <= index < 128 if kind == "bit" else index < 48
    if not valid:
        return None
    return direction, kind, index


def output_type(name: str) -> str | None:
    """The RTDE type of an output variable this fake serves, or None (answered ``NOT_FOUND``)."""
    if name in _OUTPUT_TYPES:
        return _OUTPUT_TYPES[name]
    reg = register_index(name)
    if reg is not None and reg[0] == "output":
        return _REGISTER_TYPES[reg[1]]
    return None


def input_type(name: str) -> str | None:
    """The RTDE type of an input variable this fake accepts, or None (answered ``NOT_FOUND``)."""
    if name in _INPUT_TYPES:
        return _INPUT_TYPES[name]
    reg = register_index(name)
    if reg is not None and reg[0] == "input":
        return _REGISTER_TYPES[reg[1]]
    return None


@dataclass(frozen=True)
class Recipe:
    """A negotiated recipe: its id, its variable names and their RTDE types, and the packer for them."""

    recipe_id: int
    names: tuple[str, ...]
    types: tuple[str, ...]
    packer: struct.Struct

    @classmethod
    def build(cls, recipe_id: int, names: Sequence[str], types: Sequence[str]) -> Recipe:
        fmt = ">B" + "".join(_TYPE_LAYOUT[t][0] * _TYPE_LAYOUT[t][1] for t in types)
        return cls(recipe_id, tuple(names), tuple(types), struct.Struct(fmt))

    def pack(self, values: Mapping[str, object]) -> bytes:
        """A complete data packet (header included) with ``values[name]`` for each field."""
        flat: list[object] = [self.recipe_id]
        for name, typ in zip(self.names, self.types, strict=True):
            value = values[name]
            if _TYPE_LAYOUT[typ][1] == 1:
                flat.append(value)
            else:
                flat.extend(cast(Sequence[object], value))
        body = self.packer.pack(*flat)
        return HEADER.pack(HEADER.size + len(body), DATA_PACKAGE) + body

    def unpack(self, payload: bytes) -> dict[str, object]:
        """The fields of a data package payload (recipe id byte included) by name.

        Raises:
            ValueError: the payload's size does not match the recipe.
        """
        if len(payload) != self.packer.size:
            raise ValueError(f"recipe {self.recipe_id} needs {self.packer.size} bytes, got {len(payload)}")
        flat = self.packer.unpack(payload)[1:]
        out: dict[str, object] = {}
        i = 0
        for name, typ in zip(self.names, self.types, strict=True):
            n = _TYPE_LAYOUT[typ][1]
            out[name] = flat[i] if n == 1 else list(flat[i : i + n])
            i += n
        return out


def packet(kind: int, payload: bytes = b"") -> bytes:
    """One framed packet of ``kind`` carrying ``payload``."""
    return HEADER.pack(HEADER.size + len(payload), kind) + payload


def split_names(payload: bytes) -> list[str]:
    """The comma-separated variable names of a setup request (the client adds a trailing comma)."""
    return [n for n in payload.decode("ascii", "replace").strip().split(",") if n]
