"""Where an arm's flange can go: a shell about its shoulder (base frame, mm).

A six-axis arm's reachable workspace is, to a good first approximation, the space between two spheres
about the shoulder joint. Station planning, the simulated arm, the UR driver and the calibration wizard
all ask the same question of it, so it lives here once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class ReachSphere:
    """Flange positions within ``min_reach_mm`` .. ``reach_mm`` of ``shoulder_mm`` are reachable."""

    shoulder_mm: tuple[float, float, float] = (0.0, 0.0, 181.0)
    reach_mm: float = 1300.0
    min_reach_mm: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_reach_mm < self.reach_mm:
            raise ValueError(f"reach must satisfy 0 <= min_reach_mm < reach_mm, got {self.min_reach_mm}, "
                             f"{self.reach_mm}")

    def distance_mm(self, T_base_flange: ArrayLike) -> float:
        """How far a flange pose (4x4) is from the shoulder."""
        position = np.asarray(T_base_flange, dtype=float)[:3, 3]
        return float(np.linalg.norm(position - np.asarray(self.shoulder_mm, dtype=float)))

    def contains(self, T_base_flange: ArrayLike) -> bool:
        return self.min_reach_mm <= self.distance_mm(T_base_flange) <= self.reach_mm
