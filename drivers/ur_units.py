"""The one place where the project's units meet Universal Robots' units.

The project works in millimetres and 4x4 rotation-matrix transforms (``T_base_tcp``). A UR controller
speaks metres and rotation vectors: a pose is ``[x, y, z, rx, ry, rz]`` with the position in metres and
the orientation as an axis times angle in radians, speeds in m/s and accelerations in m/s². Everything
that crosses into ur_rtde passes through these functions, so the conversion exists exactly once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

MM_PER_M = 1000.0


def pose_to_ur(T_mm: ArrayLike) -> list[float]:
    """A 4x4 transform in mm as a UR pose ``[x, y, z, rx, ry, rz]`` (metres, rotation vector in radians).

    Raises:
        ValueError: ``T_mm`` is not a finite 4x4 rigid transform.
    """
    T = _checked_transform(T_mm)
    rotvec = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    return [float(v) for v in (*(T[:3, 3] / MM_PER_M), *rotvec)]


def pose_from_ur(pose: Sequence[float]) -> NDArray[np.float64]:
    """A UR pose ``[x, y, z, rx, ry, rz]`` (metres, rotation vector) as a 4x4 transform in mm.

    Raises:
        ValueError: ``pose`` does not hold six finite numbers.
    """
    p = np.asarray(pose, dtype=float)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise ValueError(f"a UR pose needs six finite numbers, got {list(pose)!r}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(p[3:]).as_matrix()
    T[:3, 3] = p[:3] * MM_PER_M
    return T


def mm_to_m(value_mm: float) -> float:
    """A length (or a speed in mm/s, or an acceleration in mm/s²) in the metre-based unit."""
    return float(value_mm) / MM_PER_M


def m_to_mm(value_m: float) -> float:
    """A length (or a speed in m/s, or an acceleration in m/s²) in the millimetre-based unit."""
    return float(value_m) * MM_PER_M


def _checked_transform(T_mm: ArrayLike) -> NDArray[np.float64]:
    T = np.asarray(T_mm, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"expected a finite 4x4 transform, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError("the rotation part of the transform is not a proper rotation matrix")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError("the last row of a rigid transform must be [0, 0, 0, 1]")
    return T
