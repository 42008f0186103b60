"""The motion of tying: travel above a crossing, descend along the tool axis, tie, retract straight up.

For each tie the path is

    travel   above the tie at ``travel_height_mm`` (blended: free space, the only place a blend is safe)
    approach at ``approach_height_mm`` straight above the tie (exact stop: the descent starts here)
    descend  down the tool axis to the tie pose at descent speed (exact stop)
    tie      zero-length marker at the tie pose: the runner fires the gun here and sends no motion
    retract  straight up the tool axis back to ``travel_height_mm`` (blended into the next travel)

Heights are measured from each tie point up base +Z (the gun's tool z points down onto the mat, the
pose family of ``motion.poses.tool_down_pose``). A blend at a waypoint reaches ``blend`` mm
before it, so the blend radius is capped at ``travel_height_mm - approach_height_mm`` (the corner
never dips to the approach height) and at half of each neighbouring segment (UR blends must not
overlap). The gun turns about its axis to the crossing's yaw; since a tie is symmetric under a half
turn, the yaw is taken modulo pi, choosing the value nearest the current yaw within a window around
``yaw_reference_rad`` so the wrist never winds up over a long run of ties. (The controller turns by
the shortest rotation between poses, so the yaw value matters for the turn at each move, and its
running value for how far the last wrist joint has wound.)

Frames and units: base frame, mm, rad, s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motion.poses import tool_down_pose
from motion.waypoint import Waypoint

BLEND_MARGIN_MM = 0.1
"""Blends stay this far inside half of each segment: the path starts from the arm's reported pose, which
may lie a few hundredths of a mm from the controller's set-point, from which the controller measures."""
LIFT_TOLERANCE_MM = 1.0
"""A start this little below the travel height is at it (the reported pose's noise), and needs no lift."""


@dataclass(frozen=True)
class TieMotionParams:
    """Heights above the tie point (mm), speeds (mm/s), accelerations (mm/s^2), blend radius (mm).

    ``yaw_offset_rad`` is the gun's yaw relative to the bar direction (0: tool x along the bar); yaws
    are kept within ``yaw_reference_rad`` +- ``yaw_window_rad`` (see ``nearest_yaw``).
    ``tie_dwell_s`` is the gun's cycle, used only by the time estimate. A hop from one tie to the next
    (``plan_hop``) lifts the gun at least ``hop_lift_mm`` straight off the bar (its jaws clear it) and
    passes ``hop_clearance_mm`` above the highest thing between the two ties.

    Raises:
        ValueError: a value is not finite, a speed or height is not positive, or the travel height
            is below the approach height.
    """

    approach_height_mm: float = 60.0
    travel_height_mm: float = 100.0
    travel_speed_mm_s: float = 250.0
    travel_accel_mm_s2: float = 1200.0
    descent_speed_mm_s: float = 100.0
    descent_accel_mm_s2: float = 800.0
    retract_speed_mm_s: float = 150.0
    retract_accel_mm_s2: float = 1200.0
    blend_mm: float = 30.0
    yaw_offset_rad: float = 0.0
    yaw_reference_rad: float = 0.0
    yaw_window_rad: float = 1.5 * np.pi
    tie_dwell_s: float = 0.8
    hop_lift_mm: float = 15.0
    hop_clearance_mm: float = 10.0

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        positive = ("approach_height_mm", "travel_speed_mm_s", "travel_accel_mm_s2", "descent_speed_mm_s",
                    "descent_accel_mm_s2", "retract_speed_mm_s", "retract_accel_mm_s2")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.travel_height_mm < self.approach_height_mm:
            raise ValueError(f"travel_height_mm ({self.travel_height_mm}) must be at least approach_height_mm "
                             f"({self.approach_height_mm})")
        if self.yaw_window_rad < np.pi / 2:
            raise ValueError(f"yaw_window_rad must be at least pi/2, got {self.yaw_window_rad}")
        if self.blend_mm < 0 or self.tie_dwell_s < 0:
            raise ValueError("blend_mm and tie_dwell_s must not be negative")

    @property
    def safe_blend_mm(self) -> float:
        """The largest blend that stays above the approach height."""
        return min(self.blend_mm, self.travel_height_mm - self.approach_height_mm)


def yaw_of(T_base_tcp: ArrayLike) -> float:
    """The yaw (rad) of a tool-down pose: the angle of its tool x axis in the base XY plane."""
    T = np.asarray(T_base_tcp, dtype=float)
    return float(np.arctan2(T[1, 0], T[0, 0]))


def nearest_yaw(bar_yaw_rad: float, current_yaw_rad: float, reference_rad: float = 0.0,
                window_rad: float = 1.5 * np.pi) -> float:
    """The yaw equal to ``bar_yaw_rad`` modulo pi that is nearest ``current_yaw_rad``, chosen within
    (reference - window, reference + window] so that successive choices cannot wind the wrist up.

    The window must be at least pi/2 so that it always holds a candidate; the default 3pi/2 keeps a
    UR's +-2pi last wrist joint clear of its limits while almost never forcing a turn of more than
    pi/2 (only when the yaw has already wandered near the window's edge).
    """
    if not window_rad >= np.pi / 2:
        raise ValueError(f"window_rad must be at least pi/2, got {window_rad}")
    base = bar_yaw_rad + np.pi * np.round((current_yaw_rad - bar_yaw_rad) / np.pi)
    candidates = base + np.pi * np.arange(-3, 4)
    inside = candidates[(candidates > reference_rad - window_rad) & (candidates <= reference_rad + window_rad)]
    return float(inside[np.argmin(np.abs(inside - current_yaw_rad))])


def _cap_blends(waypoints: list[Waypoint], start_mm: NDArray[np.float64]) -> tuple[Waypoint, ...]:
    """Cap each blend at half of each neighbouring segment, so that consecutive blends never overlap
    and a blend never swallows a whole segment (the UR controller rejects both)."""
    positions = [start_mm, *(w.position_mm for w in waypoints)]
    out = []
    for k, w in enumerate(waypoints):
        if w.blend_mm > 0:
            before = float(np.linalg.norm(positions[k + 1] - positions[k]))
            after = float(np.linalg.norm(positions[k + 2] - positions[k + 1])) if k + 2 < len(positions) else 0.0
            blend = max(min(w.blend_mm, before / 2 - BLEND_MARGIN_MM, after / 2 - BLEND_MARGIN_MM), 0.0)
            w = Waypoint(w.T_base_tcp, w.speed_mm_s, w.accel_mm_s2, blend, w.purpose)
        out.append(w)
    return tuple(out)


def plan_tie_path(tie_points_mm: ArrayLike, bar_yaws_rad: ArrayLike, T_base_start: ArrayLike,
                  params: TieMotionParams = TieMotionParams()) -> tuple[Waypoint, ...]:
    """Waypoints that tie every point of ``tie_points_mm`` (N, 3, base, mm) in the given order.

    ``bar_yaws_rad`` (N,) is each crossing's bar direction; ``T_base_start`` the current gun TCP pose.
    If the start is below the first travel height, the path begins by rising straight up. The last
    waypoint is the final retract (exact stop).

    Raises:
        ValueError: shapes do not match or a value is not finite.
    """
    pts = np.asarray(tie_points_mm, dtype=float)
    yaws = np.asarray(bar_yaws_rad, dtype=float).reshape(-1)
    start = np.asarray(T_base_start, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"tie_points_mm must be (N, 3), got shape {pts.shape}")
    if yaws.shape != (len(pts),):
        raise ValueError(f"bar_yaws_rad must have one yaw per tie point ({len(pts)}), got {yaws.shape}")
    if start.shape != (4, 4):
        raise ValueError(f"T_base_start must be 4x4, got {start.shape}")
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(yaws)) and np.all(np.isfinite(start))):
        raise ValueError("tie points, yaws and the start pose must be finite")
    p = params
    blend = p.safe_blend_mm
    up = np.array([0.0, 0.0, 1.0])
    yaw = yaw_of(start)
    waypoints: list[Waypoint] = []
    if len(pts) and start[2, 3] < pts[0, 2] + p.travel_height_mm - LIFT_TOLERANCE_MM:
        lift = start[:3, 3].copy()
        lift[2] = pts[0, 2] + p.travel_height_mm
        waypoints.append(Waypoint(tool_down_pose(lift, yaw), p.retract_speed_mm_s, p.retract_accel_mm_s2,
                                  blend, "retract"))
    for point, bar_yaw in zip(pts, yaws, strict=True):
        yaw = nearest_yaw(float(bar_yaw) + p.yaw_offset_rad, yaw, p.yaw_reference_rad, p.yaw_window_rad)
        above = point + p.travel_height_mm * up
        waypoints += [
            Waypoint(tool_down_pose(above, yaw), p.travel_speed_mm_s, p.travel_accel_mm_s2, blend, "travel"),
            Waypoint(tool_down_pose(point + p.approach_height_mm * up, yaw), p.travel_speed_mm_s,
                     p.travel_accel_mm_s2, 0.0, "approach"),
            Waypoint(tool_down_pose(point, yaw), p.descent_speed_mm_s, p.descent_accel_mm_s2, 0.0, "descend"),
            Waypoint(tool_down_pose(point, yaw), p.descent_speed_mm_s, p.descent_accel_mm_s2, 0.0, "tie"),
            Waypoint(tool_down_pose(above, yaw), p.retract_speed_mm_s, p.retract_accel_mm_s2, blend, "retract"),
        ]
    if waypoints:
        last = waypoints[-1]
        waypoints[-1] = Waypoint(last.T_base_tcp, last.speed_mm_s, last.accel_mm_s2, 0.0, last.purpose)
    return _cap_blends(waypoints, start[:3, 3])


def plan_hop(T_base_from: ArrayLike, tie_point_mm: ArrayLike, bar_yaw_rad: float, highest_between_mm: float,
             end_above_mm: float, params: TieMotionParams = TieMotionParams()) -> tuple[Waypoint, ...]:
    """One blended move from the gun at a tie to ``end_above_mm`` above the next tie point: straight up off
    the bar, over at the height the ground between asks for, straight down.

    ``highest_between_mm`` is the highest surface within the nose's reach of the way (base z, mm; from
    ``motion.height_map``); the hop passes ``hop_clearance_mm`` above it, and at least ``hop_lift_mm``
    above both ties. It never climbs above the travel height's level: when the ground asks for more
    (or is unknown: +inf), the caller goes the long way (``plan_tie_path``) instead, and this raises.

    Raises:
        ValueError: the ground between asks for more than the travel height, or a value is not finite.
    """
    start = np.asarray(T_base_from, dtype=float)
    point = np.asarray(tie_point_mm, dtype=float).reshape(3)
    p = params
    over_z = max(highest_between_mm + p.hop_clearance_mm, start[2, 3] + p.hop_lift_mm, point[2] + p.hop_lift_mm)
    ceiling = max(start[2, 3], point[2]) + p.travel_height_mm
    if not np.isfinite(over_z) or over_z > ceiling:
        raise ValueError(f"a hop would pass at {over_z:.0f} mm, above the travel height's {ceiling:.0f} mm")
    yaw = nearest_yaw(float(bar_yaw_rad) + p.yaw_offset_rad, yaw_of(start), p.yaw_reference_rad, p.yaw_window_rad)
    up = tool_down_pose([start[0, 3], start[1, 3], over_z], yaw_of(start))
    over = tool_down_pose([point[0], point[1], over_z], yaw)
    end = tool_down_pose(point + [0.0, 0.0, end_above_mm], yaw)
    blend = p.blend_mm
    waypoints = [Waypoint(up, p.travel_speed_mm_s, p.travel_accel_mm_s2, blend, "retract"),
                 Waypoint(over, p.travel_speed_mm_s, p.travel_accel_mm_s2, blend, "travel"),
                 # Without a touch-off to end on the bar, the last of the way down is the slow descent.
                 Waypoint(end, p.travel_speed_mm_s if end_above_mm > 0 else p.descent_speed_mm_s,
                          p.travel_accel_mm_s2 if end_above_mm > 0 else p.descent_accel_mm_s2, 0.0,
                          "approach" if end_above_mm > 0 else "descend")]
    return _cap_blends(waypoints, start[:3, 3])


def split_at_ties(waypoints: Sequence[Waypoint]) -> list[tuple[Waypoint, ...]]:
    """The motions between gun firings: the path cut at each ``tie`` marker (markers dropped).

    The runner sends each chunk as one blended path and fires the gun between chunks (after every
    chunk but the last, which ends with the final retract).
    """
    chunks: list[tuple[Waypoint, ...]] = []
    current: list[Waypoint] = []
    for w in waypoints:
        if w.purpose == "tie":
            chunks.append(tuple(current))
            current = []
        else:
            current.append(w)
    chunks.append(tuple(current))
    return chunks
