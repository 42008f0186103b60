"""Universal Robots' numeric codes, as the controller reports them over RTDE and the dashboard.

Shared by the driver (to name what the arm reports) and by the fake controller (to report it), so the
two cannot drift apart. Values are from UR's RTDE guide and the dashboard server manual.
"""

from __future__ import annotations

from enum import IntEnum


class RobotMode(IntEnum):
    """RTDE ``robot_mode``; the dashboard's ``robotmode`` answers ``Robotmode: <name>``."""

    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    BACKDRIVE = 6
    RUNNING = 7
    UPDATING_FIRMWARE = 8


class SafetyMode(IntEnum):
    """RTDE ``safety_mode`` and ``safety_status``; the dashboard answers ``Safetystatus: <name>``.

    ``safety_status`` (e-Series) has two values ``safety_mode`` lacks: 12 and 13, which ``safety_mode``
    reports as SAFEGUARD_STOP.
    """

    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9
    VALIDATE_JOINT_ID = 10
    UNDEFINED_SAFETY_MODE = 11
    AUTOMATIC_MODE_SAFEGUARD_STOP = 12
    SYSTEM_THREE_POSITION_ENABLING_STOP = 13


EMERGENCY_SAFETY_MODES = frozenset({SafetyMode.SYSTEM_EMERGENCY_STOP, SafetyMode.ROBOT_EMERGENCY_STOP})
#: The safety modes in which a program runs and the arm moves. REDUCED is a normal operating mode with
#: lower limits (speed, force, momentum), entered by a safety input or a safety plane, not a stop.
MOTION_SAFETY_MODES = frozenset({SafetyMode.NORMAL, SafetyMode.REDUCED})


class RuntimeState(IntEnum):
    """RTDE ``runtime_state``: whether a program (for ur_rtde, its control script) is running."""

    STOPPING = 0
    STOPPED = 1
    PLAYING = 2
    PAUSING = 3
    PAUSED = 4
    RESUMING = 5


class SafetyStatusBit(IntEnum):
    """Bit numbers of RTDE ``safety_status_bits``."""

    NORMAL_MODE = 0
    REDUCED_MODE = 1
    PROTECTIVE_STOPPED = 2
    RECOVERY_MODE = 3
    SAFEGUARD_STOPPED = 4
    SYSTEM_EMERGENCY_STOPPED = 5
    ROBOT_EMERGENCY_STOPPED = 6
    EMERGENCY_STOPPED = 7
    VIOLATION = 8
    FAULT = 9
    STOPPED_DUE_TO_SAFETY = 10


class RobotStatusBit(IntEnum):
    """Bit numbers of RTDE ``robot_status_bits``."""

    POWER_ON = 0
    PROGRAM_RUNNING = 1
    TEACH_BUTTON_PRESSED = 2
    POWER_BUTTON_PRESSED = 3


def robot_mode_name(code: int) -> str:
    """The name of an RTDE robot mode, or ``UNKNOWN(<code>)``."""
    try:
        return RobotMode(code).name
    except ValueError:
        return f"UNKNOWN({code})"


def safety_mode_name(code: int) -> str:
    """The name of an RTDE safety mode, or ``UNKNOWN(<code>)``."""
    try:
        return SafetyMode(code).name
    except ValueError:
        return f"UNKNOWN({code})"
