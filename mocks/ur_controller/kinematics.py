"""A fake, invertible joint model for the fake controller, and its reach limit.

This is not a UR's kinematic chain. It is a simple bijection between the flange pose and six numbers
so that ``actual_q`` and ``moveJ`` are consistent with ``actual_TCP_pose``: q0 is the base yaw of the
flange position about the shoulder axis, q1 its radial distance from that axis (metres), q2 its height
(metres), q3..q5 the flange orientation as a rotation vector. Units at this boundary are UR's (the
joint vector travels over RTDE); poses are the project's 4x4 in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

Matrix4 = NDArray[np.float64]


def joints_from_flange(T_base_flange: Matrix4) -> NDArray[np.float64]:
    """The fake joint vector of a flange pose (4x4, mm)."""
    x, y, z = (np.asarray(T_base_flange, float)[:3, 3] / 1000.0).tolist()
    rotvec = Rotation.from_matrix(np.asarray(T_base_flange, float)[:3, :3]).as_rotvec()
    return np.array([math.atan2(y, x), math.hypot(x, y), z, *rotvec])


def flange_from_joints(q: NDArray[np.float64]) -> Matrix4:
    """The flange pose (4x4, mm) of a fake joint vector."""
    q = np.asarray(q, float)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(q[3:6]).as_matrix()
    T[:3, 3] = np.array([q[1] * math.cos(q[0]), q[1] * math.sin(q[0]), q[2]]) * 1000.0
    return T


@dataclass(frozen=True)
class ReachLimit:
    """The flange must stay within ``reach_mm`` of the shoulder point (base frame, mm)."""

    shoulder_mm: tuple[float, float, float] = (0.0, 0.0, 181.0)
    reach_mm: float = 1300.0

    def distance_mm(self, T_base_flange: Matrix4) -> float:
        return float(np.linalg.norm(np.asarray(T_base_flange, float)[:3, 3] - np.asarray(self.shoulder_mm)))

    def contains(self, T_base_flange: Matrix4) -> bool:
        return self.distance_mm(T_base_flange) <= self.reach_mm
