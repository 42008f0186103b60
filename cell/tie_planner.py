"""The motion package seen from the runner: tie paths and station moves as arm waypoints.

It converts ``motion.tie_motion.Waypoint`` (pure) into the arm port's ``PathWaypoint``, and cuts a tie
path at the gun's firing point, so the runner sends one blended path per crossing: the retract from
the last tie, the travel, the approach and the descent.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import tool_down_pose
from drivers.ports import PathWaypoint
from motion.tie_motion import TieMotionParams, Waypoint, plan_tie_path, split_at_ties, yaw_of


def to_port(waypoints: Sequence[Waypoint]) -> list[PathWaypoint]:
    return [PathWaypoint(w.T_base_tcp, w.speed_mm_s, w.accel_mm_s2, w.blend_mm) for w in waypoints]


class TiePathPlanner:
    """Implements the runner's TiePlanner with ``motion.tie_motion``."""

    def __init__(self, params: TieMotionParams, station_speed_mm_s: float, station_accel_mm_s2: float) -> None:
        self.params = params
        self._station_speed = station_speed_mm_s
        self._station_accel = station_accel_mm_s2

    def approach(self, T_base_tcp_now: NDArray[np.float64], tie_point_mm: NDArray[np.float64],
                 bar_yaw_rad: float) -> list[PathWaypoint]:
        """From where the gun is to the tie pose; the last waypoint IS the tie pose."""
        path = plan_tie_path(np.asarray(tie_point_mm, dtype=float)[None, :], [bar_yaw_rad], T_base_tcp_now,
                             self.params)
        before_tie = split_at_ties(path)[0]
        return to_port(before_tie)

    def retract(self, T_base_tie: NDArray[np.float64]) -> list[PathWaypoint]:
        """Straight up the tool axis to the travel height, stopping there."""
        above = T_base_tie.copy()
        above[2, 3] += self.params.travel_height_mm
        return [PathWaypoint(above, self.params.retract_speed_mm_s, self.params.retract_accel_mm_s2, 0.0)]

    def station_move(self, T_base_tcp_now: NDArray[np.float64],
                     T_base_tcp_station: NDArray[np.float64]) -> list[PathWaypoint]:
        """Rise vertically to the station's height if below it, then go straight to the station pose."""
        waypoints = []
        if T_base_tcp_now[2, 3] < T_base_tcp_station[2, 3] - 1.0:
            lift = tool_down_pose([*T_base_tcp_now[:2, 3], T_base_tcp_station[2, 3]], yaw_of(T_base_tcp_now))
            waypoints.append(PathWaypoint(lift, self._station_speed, self._station_accel, 0.0))
        waypoints.append(PathWaypoint(T_base_tcp_station, self._station_speed, self._station_accel, 0.0))
        return waypoints
