"""Motion planning for the cell: tie ordering, camera stations, the safety envelope, the tie motion.

Pure: arrays and parameters in, frozen dataclasses out; nothing here talks to a device. All geometry
is in the arm's base frame, mm and rad.
"""

from motion.envelope import EnvelopeViolation, SafetyEnvelope
from motion.move_cost import MoveProfile, move_time_s, path_time_s
from motion.ordering import order_seed, order_ties
from motion.path_time import PathTimeEstimate, estimate_path_time
from motion.poses import tool_down_pose
from motion.stations import (
    FieldOfView,
    Station,
    StationUnreachableError,
    assign_to_stations,
    next_station,
    plan_stations,
)
from motion.tie_motion import TieMotionParams, nearest_yaw, plan_tie_path, split_at_ties
from motion.waypoint import Waypoint

__all__ = [
    "EnvelopeViolation",
    "FieldOfView",
    "MoveProfile",
    "PathTimeEstimate",
    "SafetyEnvelope",
    "Station",
    "StationUnreachableError",
    "TieMotionParams",
    "Waypoint",
    "assign_to_stations",
    "estimate_path_time",
    "move_time_s",
    "nearest_yaw",
    "next_station",
    "order_seed",
    "order_ties",
    "path_time_s",
    "plan_stations",
    "plan_tie_path",
    "split_at_ties",
    "tool_down_pose",
]
