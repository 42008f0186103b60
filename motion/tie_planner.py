"""The runner's tie paths and station moves, as arm waypoints.

It cuts a tie path (``motion.tie_motion``) at the gun's firing point, so the runner sends one blended
path per crossing: the retract from the last tie, the travel, the approach and the descent.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from motion.poses import tool_down_pose
from motion.tie_motion import TieMotionParams, plan_tie_path, split_at_ties, yaw_of
from motion.waypoint import Waypoint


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

    def retract(self, T_base_tie: NDArray[np.float64]) -> list[Waypoint]:
        """Straight up the tool axis to the travel height, stopping there."""
        above = T_base_tie.copy()
        above[2, 3] += self.params.travel_height_mm
        return [Waypoint(above, self.params.retract_speed_mm_s, self.params.retract_accel_mm_s2, 0.0, "retract")]

    def station_move(self, T_base_tcp_now: NDArray[np.float64],
                     T_base_tcp_station: NDArray[np.float64]) -> list[Waypoint]:
        """Rise vertically to the station's height if below it, then go straight to the station pose."""
        waypoints = []
        if T_base_tcp_now[2, 3] < T_base_tcp_station[2, 3] - 1.0:
            lift = tool_down_pose([*T_base_tcp_now[:2, 3], T_base_tcp_station[2, 3]], yaw_of(T_base_tcp_now))
            waypoints.append(Waypoint(lift, self._station_speed, self._station_accel, 0.0))
        waypoints.append(Waypoint(T_base_tcp_station, self._station_speed, self._station_accel, 0.0))
        return waypoints
