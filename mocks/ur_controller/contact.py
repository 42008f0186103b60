"""Touch-off on the fake: where a move meets the contact surface, and the motion that ends it there.

ur_rtde's control script (PolyScope 5.4 and later) runs contact detection as a thread
(``startContactDetection``): it watches URScript's ``tool_contact`` and, on a contact, stops the move
under way (``stop_async_move``, then ``stopl(3)``) and moves back (``movel``) to the joint position at
which the contact began (``get_actual_joint_positions_history(step_back)``). ``readContactDetection``
and ``stopContactDetection`` answer whether that happened. The fake does the same against its contact
surface (``contact_surface``): the tool tip (the TCP) enters a solid, the force threshold trips
``overshoot_mm`` further on, the arm brakes at 3 m/s² along its path, then runs a ``movel`` (1.2 m/s²,
0.25 m/s, the URScript defaults) back to ``rest_mm`` past the surface. Units mm, s (simulated).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocks.trajectory import Trajectory, plan_trajectory
from mocks.ur_controller.contact_surface import ContactSurface
from mocks.ur_controller.motion import AnyLeg, TrajectoryLeg
from motion.waypoint import Waypoint

Matrix4 = NDArray[np.float64]
STOP_DECEL_MM_S2 = 3000.0  # the script's stopl(3) on a contact
RETURN_SPEED_MM_S, RETURN_ACCEL_MM_S2 = 250.0, 1200.0  # movel(q) with URScript's defaults
CYCLE_S = 0.002  # the e-Series control cycle: tool_contact's step-back counts these
_SAMPLE_S = 0.004  # chords this long in time are tested against the surface (exact on straight pieces)


@dataclass(frozen=True)
class Touch:
    """A contact found along a trajectory: times (s, from the trajectory's start) and positions (mm)."""

    t_entry: float
    t_detect: float
    p_entry: NDArray[np.float64]
    direction: NDArray[np.float64]  # unit, the TCP's heading at the entry (base frame)

    @property
    def step_back(self) -> int:
        """What ``tool_contact`` reports: control cycles from the contact's start to its detection (> 0)."""
        return max(1, round((self.t_detect - self.t_entry) / CYCLE_S))


def find_touch(trajectory: Trajectory, surface: ContactSurface, rng: np.random.Generator,
               t_from: float = 0.0) -> Touch | None:
    """The first contact of the TCP along ``trajectory`` after ``t_from`` (s) with ``surface``, detected
    once the tool tip is ``overshoot_mm`` (plus noise) past the surface; None if the move ends first (it
    then rests pressed against the surface, below the threshold)."""
    duration = trajectory.duration_s
    if duration <= t_from or not surface.solids:
        return None
    times = np.append(np.arange(t_from, duration, _SAMPLE_S), duration)
    previous = trajectory.position_at(t_from)
    for t_a, t_b in itertools.pairwise(times):
        p_b = trajectory.position_at(float(t_b))
        f = surface.first_entry(previous, p_b)
        if f is not None:
            t_entry = _refine_entry(trajectory, surface, float(t_a), float(t_b))
            p_entry = previous + f * (p_b - previous)
            velocity = trajectory.velocity_at(t_entry)
            speed = float(np.linalg.norm(velocity))
            direction = velocity / speed if speed > 0 else (p_b - previous) / max(float(np.linalg.norm(p_b - previous)),
                                                                                    1e-12)
            depth = max(surface.touch.overshoot_mm + rng.normal(0.0, surface.touch.noise_mm), 1e-3)
            t_detect = _time_past(trajectory, p_entry, depth, t_entry)
            if t_detect is None:
                return None
            return Touch(t_entry, t_detect, p_entry, direction)
        previous = p_b
    return None


def _refine_entry(trajectory: Trajectory, surface: ContactSurface, t_a: float, t_b: float) -> float:
    """The time in ``[t_a, t_b]`` at which the TCP enters the surface (bisection, to a microsecond)."""
    for _ in range(40):
        if t_b - t_a < 1e-6:
            break
        mid = 0.5 * (t_a + t_b)
        if surface.first_entry(trajectory.position_at(t_a), trajectory.position_at(mid)) is not None:
            t_b = mid
        else:
            t_a = mid
    return t_b


def _time_past(trajectory: Trajectory, p_entry: NDArray[np.float64], depth_mm: float, t_from: float) -> float | None:
    """The first time after ``t_from`` at which the TCP is ``depth_mm`` from ``p_entry``; None if never."""
    def reached(t: float) -> bool:
        return bool(np.linalg.norm(trajectory.position_at(t) - p_entry) >= depth_mm)

    if not reached(trajectory.duration_s):
        return None
    lo, hi = t_from, trajectory.duration_s
    for _ in range(60):
        if hi - lo < 1e-7:
            break
        mid = 0.5 * (lo + hi)
        if reached(mid):
            hi = mid
        else:
            lo = mid
    return hi


def touch_legs(trajectory: Trajectory, touch: Touch, surface: ContactSurface,
               rng: np.random.Generator) -> list[AnyLeg]:
    """The legs the arm runs instead of ``trajectory`` once ``touch`` is detected: the move up to the
    detection, the brake along the same path, and the ``movel`` back to where the contact began."""
    braking = trajectory.stopped(touch.t_detect, STOP_DECEL_MM_S2)
    stopped_at = braking.pose_at(braking.duration_s)
    rest = stopped_at.copy()
    rest[:3, 3] = touch.p_entry + touch.direction * max(surface.touch.rest_mm + rng.normal(0.0, surface.touch.noise_mm),
                                                        0.0)
    back = plan_trajectory(stopped_at, [Waypoint(rest, RETURN_SPEED_MM_S, RETURN_ACCEL_MM_S2, 0.0)])
    return [TrajectoryLeg(trajectory, until=touch.t_detect), TrajectoryLeg(braking), TrajectoryLeg(back)]


__all__ = ["Touch", "find_touch", "touch_legs"]
