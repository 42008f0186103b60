"""Where the TCP is at path progress rho along a ``movel`` path: its straight segments (``Line``) and
the parabolic blends at its waypoints (``Blend``), each with its pose, its rates of change and its
heading; and the small rotation helpers they need (``mocks.trajectory`` describes the model).

Units: mm, rad; poses are 4x4 ``T_base_tcp`` in the base frame.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Matrix4 = NDArray[np.float64]
Vector3 = NDArray[np.float64]

EPS_MM = 1e-9  # shorter than this a segment has no length (pure rotation or no motion)
EPS_RAD = 1e-12


# ----- rotations (small and fast: this runs for every pose the fake reports) -------------------------------
def _skew(w: Vector3) -> NDArray[np.float64]:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _exp(w: Vector3) -> NDArray[np.float64]:
    """The rotation matrix of rotation vector ``w`` (rad), by Rodrigues' formula."""
    theta = math.sqrt(float(w @ w))
    K = _skew(w)
    if theta < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(theta) / theta) * K + ((1.0 - math.cos(theta)) / theta**2) * (K @ K)


def _log(R: NDArray[np.float64]) -> Vector3:
    """The rotation vector (rad) of rotation matrix ``R``."""
    cos = min(max((float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0) / 2.0, -1.0), 1.0)
    theta = math.acos(cos)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-7:
        return 0.5 * v
    if math.pi - theta > 1e-4:
        return v * (theta / (2.0 * math.sin(theta)))
    # Near a half turn: the axis from the symmetric part (v is ill-conditioned there).
    B = (R + np.eye(3)) / 2.0
    axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
    i = int(np.argmax(axis))
    axis = B[i] / axis[i]
    axis /= np.linalg.norm(axis)
    if v @ axis < 0:
        axis = -axis
    return axis * theta


# ----- geometry: where the TCP is at path progress rho -------------------------------------------------------
class Line:
    """One segment. Progress is arc length (mm), or the angle (rad) for a segment that only rotates."""

    __slots__ = ("R0", "angle", "length", "p0", "pure_rotation", "rho_length", "u", "w")

    def __init__(self, T0: Matrix4, T1: Matrix4) -> None:
        self.p0 = T0[:3, 3]
        delta = T1[:3, 3] - self.p0
        self.length = math.sqrt(float(delta @ delta))
        self.R0 = T0[:3, :3]
        self.w = _log(self.R0.T @ T1[:3, :3])  # the turn, in the tool frame at the segment's start
        self.angle = float(math.sqrt(float(self.w @ self.w)))
        self.pure_rotation = self.length <= EPS_MM
        self.u = delta / self.length if not self.pure_rotation else np.zeros(3)
        self.rho_length = self.angle if self.pure_rotation else self.length

    def position(self, rho: float) -> Vector3:
        return self.p0 if self.pure_rotation else self.p0 + self.u * rho

    def rotation(self, rho: float) -> NDArray[np.float64]:
        if self.rho_length <= 0.0 or self.angle <= EPS_RAD:
            return self.R0
        return self.R0 @ _exp(self.w * (rho / self.rho_length))

    def linear_rate(self, rho: float) -> float:
        """|dp/drho| (mm per unit of progress)."""
        return 0.0 if self.pure_rotation else 1.0

    def angular_rate(self, rho: float) -> float:
        """|dpsi/drho| (rad per unit of progress)."""
        return self.angle / self.rho_length if self.rho_length > 0 else 0.0

    def heading(self, rho: float) -> Vector3:
        return self.u


class Blend:
    """The parabolic blend at a waypoint; progress rho in [0, 2r] runs at the blend speed."""

    __slots__ = ("R_k", "corner", "k1", "k2", "r", "rho_length", "u1", "u2")

    def __init__(self, before: Line, after: Line, corner: Vector3, R_k: NDArray[np.float64], r: float) -> None:
        self.corner = corner
        self.u1, self.u2 = before.u, after.u
        self.r = r
        self.rho_length = 2.0 * r
        self.R_k = R_k
        self.k1 = before.w / before.length  # orientation change per mm on each side (chart at R_k)
        self.k2 = after.w / after.length

    def position(self, rho: float) -> Vector3:
        return self.corner + self.u1 * (rho - self.r) + (self.u2 - self.u1) * (rho * rho / (4.0 * self.r))

    def rotation(self, rho: float) -> NDArray[np.float64]:
        psi = self.k1 * (rho - self.r) + (self.k2 - self.k1) * (rho * rho / (4.0 * self.r))
        return self.R_k @ _exp(psi)

    def _tangent(self, rho: float) -> Vector3:
        return self.u1 + (self.u2 - self.u1) * (rho / (2.0 * self.r))

    def linear_rate(self, rho: float) -> float:
        d = self._tangent(rho)
        return float(math.sqrt(float(d @ d)))

    def angular_rate(self, rho: float) -> float:
        d = self.k1 + (self.k2 - self.k1) * (rho / (2.0 * self.r))
        return float(math.sqrt(float(d @ d)))

    def heading(self, rho: float) -> Vector3:
        d = self._tangent(rho)
        n = float(math.sqrt(float(d @ d)))
        return d / n if n > 0 else self.u2


Geometry = Line | Blend


__all__ = ["EPS_MM", "EPS_RAD", "Blend", "Geometry", "Line", "Matrix4", "Vector3"]
