"""The time an arm takes to move its TCP in a straight line, rest to rest.

Why time and not distance: a UR ``moveL`` accelerates, cruises and decelerates, so a short hop costs
proportionally more than a long one and Manhattan or Euclidean length misranks orders. The model is the
trapezoidal profile: with cruise speed v (mm/s) and acceleration a (mm/s^2), a move of length d (mm)

    t(d) = d / v + v / a      if d >= v^2 / a   (reaches cruise speed)
    t(d) = 2 * sqrt(d / a)    otherwise         (triangular profile)

Both branches agree at d = v^2 / a, so t is continuous and increasing in d.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from motion.waypoint import Waypoint


@dataclass(frozen=True)
class MoveProfile:
    """Cruise speed (mm/s) and acceleration (mm/s^2) of a rest-to-rest linear move.

    Raises:
        ValueError: a value is not finite and positive.
    """

    speed_mm_s: float = 250.0
    accel_mm_s2: float = 1200.0

    def __post_init__(self) -> None:
        for name in ("speed_mm_s", "accel_mm_s2"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")

    @property
    def cruise_distance_mm(self) -> float:
        """The shortest move that reaches cruise speed, v^2 / a (mm)."""
        return self.speed_mm_s**2 / self.accel_mm_s2


def move_time_s(distance_mm: ArrayLike, profile: MoveProfile) -> NDArray[np.float64]:
    """Rest-to-rest time (s) of straight moves of the given lengths (mm), elementwise.

    Raises:
        ValueError: a distance is negative or not finite.
    """
    d = np.asarray(distance_mm, dtype=float)
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("distances must be finite and non-negative")
    v, a = profile.speed_mm_s, profile.accel_mm_s2
    long_move = d >= profile.cruise_distance_mm
    return np.where(long_move, d / v + v / a, 2.0 * np.sqrt(np.where(long_move, 0.0, d) / a))


def move_time_matrix(points_a_mm: ArrayLike, points_b_mm: ArrayLike, profile: MoveProfile) -> NDArray[np.float64]:
    """(N, M) matrix of move times (s) from each of ``points_a_mm`` (N, k) to each of ``points_b_mm`` (M, k)."""
    a = np.asarray(points_a_mm, dtype=float)
    b = np.asarray(points_b_mm, dtype=float)
    dist = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=-1))
    return move_time_s(dist, profile)


def path_time_s(points_mm: ArrayLike, start_mm: ArrayLike, order: ArrayLike, profile: MoveProfile) -> float:
    """Total move time (s) of visiting ``points_mm[order]`` from ``start_mm``, stopping at each point.

    The path is open: it ends at the last point visited. ``points_mm`` is (N, k), ``start_mm`` (k,).
    """
    pts = np.asarray(points_mm, dtype=float)
    idx = np.asarray(order, dtype=int)
    if idx.size == 0:
        return 0.0
    seq = np.vstack([np.asarray(start_mm, dtype=float)[None, :], pts[idx]])
    hops = np.sqrt((np.diff(seq, axis=0) ** 2).sum(axis=1))
    return float(move_time_s(hops, profile).sum())


def waypoints_time_s(start_mm: ArrayLike, waypoints: Sequence[Waypoint]) -> float:
    """The planner's estimate of a path's time (s): each waypoint reached rest to rest at its own speed and
    acceleration, blends ignored (so an upper bound on a blended path's time)."""
    here = np.asarray(start_mm, dtype=float)[:3]
    total = 0.0
    for w in waypoints:
        there = np.asarray(w.T_base_tcp, dtype=float)[:3, 3]
        total += float(move_time_s(np.linalg.norm(there - here), MoveProfile(w.speed_mm_s, w.accel_mm_s2)))
        here = there
    return total
