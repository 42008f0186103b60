"""Checks the UR driver makes before and around motion: limits, reach, standstill, and what a
controller state means as an error. Units are the project's (mm, mm/s, mm/s²) except where the
argument is an RTDE value (noted).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import invert, rotation_angle_deg
from drivers.errors import ArmFault, EmergencyStopError, ProtectiveStopError, ReachError
from drivers.ur_codes import MOTION_SAFETY_MODES, RobotMode, RuntimeState, robot_mode_name, safety_mode_name
from motion.reach import ReachSphere

DEVICE = "arm"
# ur_rtde's own limits for moveL (it raises beyond them); here in mm.
MAX_TOOL_SPEED_MM_S, MAX_TOOL_ACCEL_MM_S2, MAX_BLEND_MM = 3000.0, 150000.0, 2000.0
#: ur_rtde writes path values with 6 significant digits (<= 1 µm at the arm's reach); a trimmed blend
#: keeps this much below the limit so rounding cannot push it over.
BLEND_ROUNDING_MM = 0.002


def check_reach(reach: ReachSphere, targets_tcp: Sequence[NDArray[np.float64]],
                T_flange_tcp: NDArray[np.float64]) -> None:
    """Raise ReachError for the first TCP target whose flange lies outside ``reach``."""
    for i, T in enumerate(targets_tcp):
        flange = np.asarray(T, float) @ invert(T_flange_tcp)
        d = reach.distance_mm(flange)
        if not reach.contains(flange):
            raise ReachError(DEVICE, f"target {i} puts the flange {d:.0f} mm from the shoulder, beyond the "
                                     f"{reach.reach_mm:.0f} mm reach; nothing moved")


def blocks_motion(receive: Any) -> bool:
    """Whether the state on an ``RTDEReceiveInterface`` forbids motion: a stop, not RUNNING, or a safety
    mode other than NORMAL and REDUCED (REDUCED only lowers the controller's limits)."""
    return bool(receive.isEmergencyStopped() or receive.isProtectiveStopped()
                or int(receive.getSafetyMode()) not in MOTION_SAFETY_MODES
                or int(receive.getRobotMode()) != RobotMode.RUNNING)


def state_error(receive: Any, action: str) -> ArmFault:
    """The error that explains, from the state on an ``RTDEReceiveInterface``, why ``action`` failed."""
    mode, safety = int(receive.getRobotMode()), int(receive.getSafetyMode())
    if receive.isEmergencyStopped():
        return EmergencyStopError(DEVICE, f"{action}: the arm is emergency-stopped; release the e-stop, then "
                                          "power on and release the brakes", code=safety_mode_name(safety))
    if receive.isProtectiveStopped():
        return ProtectiveStopError(DEVICE, f"{action}: the arm is in a protective stop; unlock it once the "
                                           "operator has confirmed the cell is safe", code=safety_mode_name(safety))
    if safety not in MOTION_SAFETY_MODES:
        return ArmFault(DEVICE, f"{action}: safety status is {safety_mode_name(safety)}",
                        code=safety_mode_name(safety))
    if mode != RobotMode.RUNNING:
        return ArmFault(DEVICE, f"{action}: the arm is {robot_mode_name(mode)}, not RUNNING "
                                "(power_on() and release_brakes() need the operator)", code=robot_mode_name(mode))
    if int(receive.getRuntimeState()) != RuntimeState.PLAYING:
        return ArmFault(DEVICE, f"{action}: the control script is not running on the controller",
                        code="SCRIPT_STOPPED")
    return ArmFault(DEVICE, f"{action}: the controller refused the command")


def is_steady(tcp_speed: Sequence[float]) -> bool:
    """Whether an RTDE TCP speed (m/s, rad/s) is a standstill: below 0.1 mm/s and 0.06 deg/s."""
    v = np.asarray(tcp_speed, dtype=float)
    return bool(np.linalg.norm(v[:3]) < 1e-4 and np.linalg.norm(v[3:]) < 1e-3)


def check_motion_limits(speed_mm_s: float, accel_mm_s2: float, blend_mm: float) -> None:
    """Raise ValueError for values the controller would reject (ur_rtde's own limits)."""
    if not 0 < speed_mm_s <= MAX_TOOL_SPEED_MM_S:
        raise ValueError(f"tool speed must be in (0, {MAX_TOOL_SPEED_MM_S:.0f}] mm/s, got {speed_mm_s}")
    if not 0 < accel_mm_s2 <= MAX_TOOL_ACCEL_MM_S2:
        raise ValueError(f"tool acceleration must be in (0, {MAX_TOOL_ACCEL_MM_S2:.0f}] mm/s², got {accel_mm_s2}")
    if not 0 <= blend_mm <= MAX_BLEND_MM:
        raise ValueError(f"blend radius must be in [0, {MAX_BLEND_MM:.0f}] mm, got {blend_mm}")


def fit_blends(start_tcp: NDArray[np.float64], targets_tcp: Sequence[NDArray[np.float64]],
               blends_mm: Sequence[float], slack_mm: float) -> list[float]:
    """The blend radii (mm) the controller will accept: at most half of either segment each one joins.

    A UR controller stops the program on overlapping blends. It measures the first segment from its
    set-point (``start_tcp`` here: RTDE ``target_TCP_pose``), while a planner caps blends at half a
    segment measured from the arm's *reported* pose, which differs by the arm's repeatability. An
    excess within ``slack_mm`` is that artefact and is trimmed; a larger one is a planning error and is
    refused. The last waypoint's blend is returned unchanged (the path ends at rest). Poses 4x4, mm.

    Raises:
        ValueError: a blend exceeds half of an adjacent segment by more than ``slack_mm``.
    """
    points = [np.asarray(start_tcp, float)[:3, 3], *(np.asarray(T, float)[:3, 3] for T in targets_tcp)]
    lengths = [float(np.linalg.norm(b - a)) for a, b in itertools.pairwise(points)]
    fitted = [float(b) for b in blends_mm]
    for k, blend in enumerate(fitted[:-1]):
        limit = 0.5 * min(lengths[k], lengths[k + 1])
        if blend > limit + slack_mm:
            raise ValueError(f"blend radius {blend:.2f} mm at waypoint {k} exceeds half of an adjacent segment "
                             f"({lengths[k]:.2f} mm before, {lengths[k + 1]:.2f} mm after): the blends would "
                             "overlap and the controller would stop the program")
        fitted[k] = min(blend, max(limit - BLEND_ROUNDING_MM, 0.0))
    return fitted


def segment_time(T_from: NDArray[np.float64], T_to: NDArray[np.float64], speed: float, accel: float) -> float:
    """A generous estimate of one trapezoidal segment's duration (s), for the arrival deadline."""
    distance = float(np.linalg.norm(np.asarray(T_to)[:3, 3] - np.asarray(T_from)[:3, 3]))
    distance = max(distance, math.radians(rotation_angle_deg(T_from[:3, :3], T_to[:3, :3])) * 100.0)
    return distance / speed + 2.0 * speed / accel
