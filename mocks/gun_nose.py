"""The simulated gun's physical nose: which crossings it can reach, whatever the cell's policy says.

The cell keeps its own clearance policy (``[gun] clearance_radius_mm``, checked against the depth it
sees). The simulator decides physically, from this nose, so that a policy that is too bold shows up
as a tie that did not catch, and one that is too timid as a crossing skipped that could have been
tied. A crossing is out of the nose's reach when any clutter footprint lies within ``radius_mm`` of it
in plan: the nose would land on the clutter before its tip reached the tie point.

Frames: the mat frame (``mocks.mat``), mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocks.mat import Mat, MatCrossing


@dataclass(frozen=True)
class GunNose:
    """``radius_mm``: half the nose's width, about its tip. ``capture_mm``: how far (in 3D) the tip may
    be from a crossing's tie point and still close the wire round both bars."""

    radius_mm: float = 55.0
    capture_mm: float = 5.0

    def __post_init__(self) -> None:
        if not (self.radius_mm > 0 and self.capture_mm > 0):
            raise ValueError(f"nose radius and capture distance must be positive, got {self}")

    def blocked(self, mat: Mat, point_mat_mm: NDArray[np.float64]) -> bool:
        """Whether clutter stands in the nose's way at a point (mat frame, mm)."""
        xy = np.asarray(point_mat_mm, dtype=float)[None, :2]
        return any(float(box.plan_distance_mm(xy)[0]) < self.radius_mm for box in mat.clutter)

    def reachable(self, mat: Mat) -> tuple[MatCrossing, ...]:
        """The crossings this nose can tie."""
        return tuple(c for c in mat.crossings if not self.blocked(mat, c.tie_point_mm))
