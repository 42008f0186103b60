"""The tool poses the cell moves through, and the rigid-transform arithmetic motion needs.

Motion imports nothing of calibration or vision, so the few transform operations it needs come from
scipy's ``RigidTransform`` rather than from ``calibration.transforms``. A transform ``T_a_b`` is a 4x4
matrix in millimetres mapping points in frame b into frame a.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import RigidTransform, Rotation


def tool_down_pose(position_mm: ArrayLike, yaw_rad: float = 0.0) -> NDArray[np.float64]:
    """A tool pose whose z axis points straight down (base -Z), rotated by ``yaw_rad`` about it.

    At yaw 0 the tool x axis is base +X. This is the pose family the cell uses to look at and tie
    the mat, which lies in the base XY plane.
    """
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_rad).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = np.asarray(position_mm, dtype=float).reshape(3)
    return T


def inverse(T: ArrayLike) -> NDArray[np.float64]:
    """The inverse of a rigid 4x4 transform."""
    return np.asarray(RigidTransform.from_matrix(np.asarray(T, dtype=float)).inv().as_matrix())


def transform_points(T: ArrayLike, points_mm: ArrayLike) -> NDArray[np.float64]:
    """Map (N, 3) or (3,) points through the rigid transform T."""
    return np.asarray(RigidTransform.from_matrix(np.asarray(T, dtype=float)).apply(np.asarray(points_mm, float)))
