"""How long a tie path takes on the trapezoidal model, blended or stopping at every waypoint.

Used by the sim to report cycle time per tie, and to compare the blended path with the seed's style
(a separate rest-to-rest ``moveL`` for every waypoint).

Model: waypoints with a zero blend radius (and, with ``blended=False``, all of them) are stops; the
segments between two stops form a run. A run of one segment takes the rest-to-rest trapezoid time
``t(d)`` of ``motion.move_cost``. A run of several segments blended together cruises through them:
each segment costs its length over its speed, plus one acceleration at the start and one deceleration
at the end (v/2a each), and each blend cuts its corner by the chord, shortening the path by
2r(1 - cos(phi/2)) for a turn of phi. The estimate ignores speed changes inside a blend and the
wrist's rotation limits; it is a planning figure, not a controller simulation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from motion.move_cost import MoveProfile, move_time_s


@dataclass(frozen=True)
class PathTimeEstimate:
    """Motion time (s), gun time (s, ties x dwell), their sum, and the number of ties."""

    motion_s: float
    tie_s: float
    ties: int

    @property
    def total_s(self) -> float:
        return self.motion_s + self.tie_s

    @property
    def per_tie_s(self) -> float:
        """Total time per tie (s); nan when the path has no tie."""
        return self.total_s / self.ties if self.ties else float("nan")


def _run_time(lengths: list[float], speeds: list[float], accels: list[float], savings: float) -> float:
    if len(lengths) == 1:
        return float(move_time_s(lengths[0], MoveProfile(speeds[0], accels[0])))
    cruise = sum(d / v for d, v in zip(lengths, speeds, strict=True)) - savings / max(speeds)
    ramps = speeds[0] / (2 * accels[0]) + speeds[-1] / (2 * accels[-1])
    # Never faster than accelerating flat out over the whole run and braking at the end.
    total = max(sum(lengths) - savings, 0.0)
    floor = 2.0 * np.sqrt(total / max(accels))
    return max(cruise + ramps, float(floor))


def estimate_path_time(waypoints: Sequence[Any], start_mm: ArrayLike, *, blended: bool = True,
                       tie_dwell_s: float = 0.0) -> PathTimeEstimate:
    """Estimate the time of a path of waypoints (``T_base_tcp``, ``speed_mm_s``, ``accel_mm_s2``,
    ``blend_mm``, optional ``purpose``) from ``start_mm`` (3,). ``purpose == "tie"`` markers count as
    ties, each adding ``tie_dwell_s``.

    Raises:
        ValueError: a speed or acceleration is not positive.
    """
    previous = np.asarray(start_mm, dtype=float).reshape(3)
    motion = 0.0
    ties = 0
    lengths: list[float] = []
    speeds: list[float] = []
    accels: list[float] = []
    savings = 0.0
    last_dir: np.ndarray | None = None
    pending_blend = 0.0
    for w in waypoints:
        if getattr(w, "purpose", None) == "tie":
            ties += 1
        pos = np.asarray(w.T_base_tcp, dtype=float)[:3, 3]
        step = pos - previous
        d = float(np.linalg.norm(step))
        if w.speed_mm_s <= 0 or w.accel_mm_s2 <= 0:
            raise ValueError(f"waypoint speed and acceleration must be positive, got {w.speed_mm_s}, {w.accel_mm_s2}")
        if d > 1e-9:
            direction = step / d
            if pending_blend > 0 and last_dir is not None:
                phi = float(np.arccos(np.clip(direction @ last_dir, -1.0, 1.0)))
                savings += 2 * pending_blend * (1 - np.cos(phi / 2))
            lengths.append(d)
            speeds.append(float(w.speed_mm_s))
            accels.append(float(w.accel_mm_s2))
            last_dir = direction
        blend = float(w.blend_mm) if blended else 0.0
        if blend <= 0 and lengths:
            motion += _run_time(lengths, speeds, accels, savings)
            lengths, speeds, accels, savings, last_dir = [], [], [], 0.0, None
        pending_blend = blend
        previous = pos
    if lengths:
        motion += _run_time(lengths, speeds, accels, savings)
    return PathTimeEstimate(motion_s=float(motion), tie_s=ties * tie_dwell_s, ties=ties)
