"""One waypoint of a linear path: the type the planner produces and every arm port consumes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Purpose = Literal["move", "travel", "approach", "descend", "tie", "retract"]


@dataclass(frozen=True, eq=False)
class Waypoint:
    """``T_base_tcp`` (4x4, mm) is the TCP target; ``speed_mm_s`` and ``accel_mm_s2`` govern the segment
    that ends here; ``blend_mm`` is the blend radius around this waypoint (0 = stop exactly there).
    ``purpose`` says what the segment is for (a tie path's "tie" marker carries no motion)."""

    T_base_tcp: NDArray[np.float64]
    speed_mm_s: float
    accel_mm_s2: float
    blend_mm: float = 0.0
    purpose: Purpose = "move"

    @property
    def position_mm(self) -> NDArray[np.float64]:
        return self.T_base_tcp[:3, 3]
