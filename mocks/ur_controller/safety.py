"""What each UR safety status does to the fake robot, as one table.

A real controller reports its safety state twice over RTDE: ``safety_status`` (e-Series, 13 values)
and ``safety_mode`` (the older, coarser one), plus ``safety_status_bits``. Each state stops the arm
in its own way (or not at all), stops or pauses the program, may cut arm power, and is left by its
own action: the operator unlocks a protective stop, releases an e-stop button, resets a safeguard,
restarts safety after a fault. The rules below are from UR's manuals, simplified where noted in
docs/ur-fake-controller.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.ur_codes import SafetyMode, SafetyStatusBit

B = SafetyStatusBit


@dataclass(frozen=True)
class SafetyRule:
    """One safety status: how the arm stops, what happens to the program, and how it is left.

    ``stop_decel_mm_s2``: None = the arm keeps moving, ``math.inf`` = it stops where it is (category 0
    or 1), else a controlled stop at that deceleration (category 2). ``program``: "runs", "paused" or
    "stopped". ``cleared_by``: the action that returns to NORMAL ("" for NORMAL itself). ``severity``
    orders the stops: while one holds, a stop of the same or a lower severity changes nothing (a
    protective stop cannot replace an e-stop).
    """

    mode: SafetyMode
    stop_decel_mm_s2: float | None
    program: str
    powers_off: bool
    bits: tuple[SafetyStatusBit, ...]
    cleared_by: str
    severity: int

    @property
    def is_stop(self) -> bool:
        return self.stop_decel_mm_s2 is not None


CLEAR_SAFETY = "clear safety"  # the fault port: a safety input is released (reduced, safeguard, recovery)
UNLOCK = "unlock protective stop"  # the dashboard, 5 s after the stop at the earliest
RELEASE_ESTOP = "clear estop"  # the fault port: the operator releases the e-stop button
RESTART_SAFETY = "restart safety"  # the dashboard, after a violation or a fault

_SAFEGUARD = SafetyRule(SafetyMode.SAFEGUARD_STOP, 3000.0, "paused", False,
                        (B.SAFEGUARD_STOPPED, B.STOPPED_DUE_TO_SAFETY), CLEAR_SAFETY, 2)

RULES: dict[SafetyMode, SafetyRule] = {
    SafetyMode.NORMAL: SafetyRule(SafetyMode.NORMAL, None, "runs", False, (B.NORMAL_MODE,), "", 0),
    SafetyMode.REDUCED: SafetyRule(SafetyMode.REDUCED, None, "runs", False, (B.REDUCED_MODE,), CLEAR_SAFETY, 1),
    SafetyMode.PROTECTIVE_STOP: SafetyRule(SafetyMode.PROTECTIVE_STOP, 20000.0, "stopped", False,
                                           (B.PROTECTIVE_STOPPED, B.STOPPED_DUE_TO_SAFETY), UNLOCK, 3),
    SafetyMode.RECOVERY: SafetyRule(SafetyMode.RECOVERY, math.inf, "stopped", False, (B.RECOVERY_MODE,),
                                    CLEAR_SAFETY, 3),
    SafetyMode.SAFEGUARD_STOP: _SAFEGUARD,
    SafetyMode.AUTOMATIC_MODE_SAFEGUARD_STOP: _SAFEGUARD,
    SafetyMode.SYSTEM_THREE_POSITION_ENABLING_STOP: _SAFEGUARD,
    SafetyMode.SYSTEM_EMERGENCY_STOP: SafetyRule(
        SafetyMode.SYSTEM_EMERGENCY_STOP, math.inf, "stopped", True,
        (B.SYSTEM_EMERGENCY_STOPPED, B.EMERGENCY_STOPPED, B.STOPPED_DUE_TO_SAFETY), RELEASE_ESTOP, 5),
    SafetyMode.ROBOT_EMERGENCY_STOP: SafetyRule(
        SafetyMode.ROBOT_EMERGENCY_STOP, math.inf, "stopped", True,
        (B.ROBOT_EMERGENCY_STOPPED, B.EMERGENCY_STOPPED, B.STOPPED_DUE_TO_SAFETY), RELEASE_ESTOP, 5),
    SafetyMode.VIOLATION: SafetyRule(SafetyMode.VIOLATION, math.inf, "stopped", True,
                                     (B.VIOLATION, B.STOPPED_DUE_TO_SAFETY), RESTART_SAFETY, 4),
    SafetyMode.FAULT: SafetyRule(SafetyMode.FAULT, math.inf, "stopped", True,
                                 (B.FAULT, B.STOPPED_DUE_TO_SAFETY), RESTART_SAFETY, 4),
}
#: Statuses the fault port can inject (VALIDATE_JOINT_ID and UNDEFINED are transient boot states).
INJECTABLE = frozenset(RULES) - {SafetyMode.NORMAL}


def rule(status: SafetyMode) -> SafetyRule:
    """The rule for ``status``.

    Raises:
        ValueError: the fake does not simulate that status.
    """
    try:
        return RULES[status]
    except KeyError:
        raise ValueError(f"safety status {status.name} is not simulated") from None


def status_bits(status: SafetyMode) -> int:
    """RTDE ``safety_status_bits`` for ``status``."""
    value = 0
    for bit in rule(status).bits:
        value |= 1 << bit
    return value


def parse_status(name: str) -> SafetyMode:
    """A safety status by its name (case-insensitive), for the fault port.

    Raises:
        ValueError: unknown name, or one that cannot be injected.
    """
    try:
        status = SafetyMode[name.upper()]
    except KeyError:
        raise ValueError(f"unknown safety status {name!r}; known: "
                         f"{', '.join(s.name for s in sorted(INJECTABLE))}") from None
    if status not in INJECTABLE:
        raise ValueError(f"safety status {status.name} cannot be injected")
    return status
