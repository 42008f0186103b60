"""Can the arm tie this crossing from where its base stands? Checked per tie, before it is planned.

The reach sphere about the shoulder says where the flange could be, not whether the arm can hold the
gun pointing down there: near the base, high or far out, a tool-down pose may need a joint beyond its
limit or may not exist at all. So every tie is checked with the arm's real kinematics (the nominal UR10e,
``motion.ur_kinematics``) at each pose its cycle needs: the tie pose, the pose above it where the
descent starts, and the retract. A tie is symmetric under a half turn of the gun, so either yaw will do.
A crossing out of reach waits for another placement; a cell never learns about reach from a protective
stop.

Frames: the arm's base frame, mm, rad.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motion.poses import inverse, tool_down_pose
from motion.ur_kinematics import ur10e_reachable


@dataclass(frozen=True)
class TieReach:
    """``T_flange_tcp``: the gun on the flange (4x4, mm); ``heights_mm``: above the tie point, the other
    poses of a tie's cycle (the descent's start, the retract) that must be reachable too."""

    T_flange_tcp: NDArray[np.float64]
    heights_mm: tuple[float, ...] = (60.0, 100.0)
    flange_reachable: Callable[[NDArray[np.float64]], bool] = field(default=ur10e_reachable)
    box_xy_mm: tuple[tuple[float, float], tuple[float, float]] | None = None
    """The safety envelope's box in base XY (min, max), if any: a tie point must lie inside it by the
    farthest the tool's carried points (the camera) stand out from the TCP sideways, whatever the yaw."""
    carried_reach_mm: float = 0.0

    def inside_box(self, points_mm: ArrayLike) -> NDArray[np.bool_]:
        """Which (N, 2|3) base points lie inside the box by the carried points' reach (all, without a box)."""
        p = np.atleast_2d(np.asarray(points_mm, dtype=float))[:, :2]
        if self.box_xy_mm is None:
            return np.ones(len(p), dtype=bool)
        lo = np.asarray(self.box_xy_mm[0]) + self.carried_reach_mm
        hi = np.asarray(self.box_xy_mm[1]) - self.carried_reach_mm
        return np.asarray(np.all((p >= lo) & (p <= hi), axis=1))

    def reaches(self, tie_point_mm: ArrayLike, yaw_rad: float) -> bool:
        """Whether the whole tie cycle at ``tie_point_mm`` (base, mm) is reachable at ``yaw_rad`` or a half
        turn from it, inside the envelope's box."""
        point = np.asarray(tie_point_mm, dtype=float).reshape(3)
        if not self.inside_box(point)[0]:
            return False
        T_tcp_flange = inverse(self.T_flange_tcp)
        for yaw in (yaw_rad, yaw_rad + np.pi):
            poses = [tool_down_pose(point + [0.0, 0.0, h], yaw) for h in (0.0, *self.heights_mm)]
            if all(self.flange_reachable(T @ T_tcp_flange) for T in poses):
                return True
        return False

    def reaches_all(self, tie_points_mm: ArrayLike, yaws_rad: ArrayLike) -> NDArray[np.bool_]:
        """``reaches`` for (N, 3) points and (N,) yaws."""
        points = np.asarray(tie_points_mm, dtype=float).reshape(-1, 3)
        yaws = np.broadcast_to(np.asarray(yaws_rad, dtype=float), (len(points),))
        return np.array([self.reaches(p, float(y)) for p, y in zip(points, yaws, strict=True)], dtype=bool)
