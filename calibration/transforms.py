"""Rigid transforms as 4x4 homogeneous matrices in millimetres.

Naming follows the project's convention: ``T_a_b`` maps points in frame b into frame a, so
``p_base = T_base_camera @ p_camera``. Rotations come from scipy, which keeps the maths in one
well-tested place.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

Matrix4 = NDArray[np.float64]


def make_transform(rotation: ArrayLike, translation_mm: ArrayLike) -> Matrix4:
    """Compose a 4x4 transform from a 3x3 rotation matrix and a translation in mm."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(rotation, dtype=float)
    T[:3, 3] = np.asarray(translation_mm, dtype=float).reshape(3)
    return T


def invert(T: ArrayLike) -> Matrix4:
    """Invert a rigid transform without a general matrix inverse."""
    T = np.asarray(T, dtype=float)
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def apply(T: ArrayLike, points_mm: ArrayLike) -> NDArray[np.float64]:
    """Map (N, 3) or (3,) points through T."""
    T = np.asarray(T, dtype=float)
    pts = np.asarray(points_mm, dtype=float)
    return pts @ T[:3, :3].T + T[:3, 3]


def rot_x(angle_rad: float) -> NDArray[np.float64]:
    return Rotation.from_euler("x", angle_rad).as_matrix()


def rot_y(angle_rad: float) -> NDArray[np.float64]:
    return Rotation.from_euler("y", angle_rad).as_matrix()


def rot_z(angle_rad: float) -> NDArray[np.float64]:
    return Rotation.from_euler("z", angle_rad).as_matrix()


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """The angle of the rotation that takes R_a to R_b, in degrees."""
    delta = np.asarray(R_a, dtype=float).T @ np.asarray(R_b, dtype=float)
    return float(np.degrees(Rotation.from_matrix(delta).magnitude()))

