"""The runner's tie paths and station moves, as arm waypoints.

It cuts a tie path (``motion.tie_motion``) at the gun's firing point, so the runner sends one blended
path per crossing: the retract from the last tie, the travel, the approach and the descent.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from motion.poses import tool_down_pose
from motion.tie_motion import TieMotionParams, plan_hop, plan_tie_path, split_at_ties, yaw_of
from motion.waypoint import Waypoint


@dataclass(frozen=True)
class TouchOff:
    """The last part of the descent as a guarded move that ends on contact with the top bar: it starts
    ``start_above_mm`` above the predicted tie point and may go ``overtravel_mm`` below it, at
    ``speed_mm_s`` / ``accel_mm_s2``. A contact more than ``drift_limit_mm`` from the prediction means
    the depth calibration no longer holds."""

    start_above_mm: float = 10.0
    overtravel_mm: float = 8.0
    speed_mm_s: float = 25.0
    accel_mm_s2: float = 500.0
    drift_limit_mm: float = 3.0

    def start(self, T_base_tie: NDArray[np.float64]) -> NDArray[np.float64]:
        return _raised(T_base_tie, self.start_above_mm)

    def end(self, T_base_tie: NDArray[np.float64]) -> NDArray[np.float64]:
        return _raised(T_base_tie, -self.overtravel_mm)


def _raised(T: NDArray[np.float64], dz_mm: float) -> NDArray[np.float64]:
    out = np.array(T, dtype=float)
    out[2, 3] += dz_mm
    return out


class TiePathPlanner:
    """Tie paths with ``motion.tie_motion``; station moves rise first, then go straight."""

    def __init__(self, params: TieMotionParams, station_speed_mm_s: float, station_accel_mm_s2: float) -> None:
        self.params = params
        self._station_speed = station_speed_mm_s
        self._station_accel = station_accel_mm_s2

    def approach(self, T_base_tcp_now: NDArray[np.float64], tie_point_mm: NDArray[np.float64],
                 bar_yaw_rad: float) -> list[Waypoint]:
        """From where the gun is to the tie pose; the last waypoint IS the tie pose."""
        path = plan_tie_path(np.asarray(tie_point_mm, dtype=float)[None, :], [bar_yaw_rad], T_base_tcp_now,
                             self.params)
        return list(split_at_ties(path)[0])

    def approach_for_touch(self, T_base_tcp_now: NDArray[np.float64], tie_point_mm: NDArray[np.float64],
                           bar_yaw_rad: float, touch: TouchOff) -> tuple[list[Waypoint], NDArray[np.float64]]:
        """The approach, ending ``touch.start_above_mm`` above the predicted tie pose, and that pose."""
        waypoints = self.approach(T_base_tcp_now, tie_point_mm, bar_yaw_rad)
        T_tie = np.asarray(waypoints[-1].T_base_tcp)
        waypoints[-1] = replace(waypoints[-1], T_base_tcp=touch.start(T_tie))
        return waypoints, T_tie

    def hop(self, T_base_tie_now: NDArray[np.float64], tie_point_mm: NDArray[np.float64], bar_yaw_rad: float,
            highest_between_mm: float, touch: TouchOff | None) -> tuple[list[Waypoint], NDArray[np.float64]] | None:
        """From one tie to the next in one blended up-over-down move, ending where the touch-off starts (or
        at the tie pose without one); and the predicted tie pose. None when the ground between is too high
        or unknown for a hop (then take ``approach``)."""
        end_above = touch.start_above_mm if touch is not None else 0.0
        try:
            path = plan_hop(T_base_tie_now, tie_point_mm, bar_yaw_rad, highest_between_mm, end_above, self.params)
        except ValueError:
            return None
        T_tie = _raised(np.asarray(path[-1].T_base_tcp), -end_above)
        return list(path), T_tie

    def retract(self, T_base_tie: NDArray[np.float64]) -> list[Waypoint]:
        """Straight up the tool axis to the travel height, stopping there."""
        above = T_base_tie.copy()
        above[2, 3] += self.params.travel_height_mm
        return [Waypoint(above, self.params.retract_speed_mm_s, self.params.retract_accel_mm_s2, 0.0, "retract")]

    def turn_in_place(self, T_base_tcp_now: NDArray[np.float64], turn_rad: float) -> list[Waypoint]:
        """Turn the tool about its own axis by ``turn_rad`` where it is, in pieces of at most 120° (a
        straight move turns the short way, so a full turn needs three): a full turn ends on the same pose
        with the last wrist joint a whole turn further, which unwinds a wrist near its limit."""
        pieces = max(1, int(np.ceil(abs(turn_rad) / np.radians(120.0) - 1e-9)))
        out = []
        for k in range(1, pieces + 1):
            spin = np.eye(4)
            c, s = np.cos(turn_rad * k / pieces), np.sin(turn_rad * k / pieces)
            spin[:2, :2] = [[c, -s], [s, c]]
            out.append(Waypoint(np.asarray(T_base_tcp_now, dtype=float) @ spin, self._station_speed,
                                self._station_accel, 0.0))
        return out

    def station_move(self, T_base_tcp_now: NDArray[np.float64],
                     T_base_tcp_station: NDArray[np.float64]) -> list[Waypoint]:
        """Rise vertically to the station's height if below it, then go straight to the station pose."""
        waypoints = []
        if T_base_tcp_now[2, 3] < T_base_tcp_station[2, 3] - 1.0:
            lift = tool_down_pose([*T_base_tcp_now[:2, 3], T_base_tcp_station[2, 3]], yaw_of(T_base_tcp_now))
            waypoints.append(Waypoint(lift, self._station_speed, self._station_accel, 0.0))
        waypoints.append(Waypoint(T_base_tcp_station, self._station_speed, self._station_accel, 0.0))
        return waypoints
