"""The fake arm's motion model: TCP paths timed by the trajectory model, and joint moves.

Units are the project's: mm, radians, seconds of simulated time. A motion is a chain of legs run one
after the other. A linear leg (``TrajectoryLeg``) is a ``mocks.trajectory.Trajectory``: ``movel`` and
blended paths as a UR controller runs them (blends within the half-segment rule, corner speeds capped
by curvature and acceleration, the tool's angular limits, rest-to-rest at exact stops). A joint leg
(``Leg``) is a curve parameterised by a length ``s`` with a trapezoidal speed profile ``s(t)``: it
interpolates the fake joint vector. Stopping decelerates along the same path, which is how a UR
``stopl`` behaves.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mocks.trajectory import ToolLimits, Trajectory, plan_trajectory
from motion.waypoint import Waypoint

Matrix4 = NDArray[np.float64]


class Profile:
    """A speed profile: distance ``s(t)`` along a curve of known length, for ``0 <= t <= duration``."""

    duration: float
    length: float

    def s(self, t: float) -> float:
        raise NotImplementedError

    def v(self, t: float) -> float:
        raise NotImplementedError


@dataclass
class Trapezoid(Profile):
    """Accelerate at ``accel`` to ``speed``, cruise, decelerate to rest after ``length`` (triangular if short)."""

    length: float
    speed: float
    accel: float

    def __post_init__(self) -> None:
        if self.speed <= 0 or self.accel <= 0:
            raise ValueError(f"speed and acceleration must be positive, got {self.speed}, {self.accel}")
        if self.length <= 0:
            self.t_acc, self.v_peak, self.t_cruise = 0.0, 0.0, 0.0
        elif self.length < self.speed**2 / self.accel:
            self.t_acc = math.sqrt(self.length / self.accel)
            self.v_peak, self.t_cruise = self.accel * self.t_acc, 0.0
        else:
            self.t_acc, self.v_peak = self.speed / self.accel, self.speed
            self.t_cruise = (self.length - self.speed**2 / self.accel) / self.speed
        self.duration = 2 * self.t_acc + self.t_cruise

    def s(self, t: float) -> float:
        t = min(max(t, 0.0), self.duration)
        d_acc = 0.5 * self.accel * self.t_acc**2
        if t < self.t_acc:
            return 0.5 * self.accel * t * t
        if t < self.t_acc + self.t_cruise:
            return d_acc + self.v_peak * (t - self.t_acc)
        td = self.duration - t
        return self.length - 0.5 * self.accel * td * td

    def v(self, t: float) -> float:
        if t <= 0 or t >= self.duration:
            return 0.0
        if t < self.t_acc:
            return self.accel * t
        if t < self.t_acc + self.t_cruise:
            return self.v_peak
        return self.accel * (self.duration - t)


@dataclass
class Deceleration(Profile):
    """From ``s0`` at speed ``v0``, decelerate at ``decel`` to rest (never past ``limit``)."""

    s0: float
    v0: float
    decel: float
    limit: float

    def __post_init__(self) -> None:
        self.duration = self.v0 / self.decel if self.v0 > 0 and self.decel > 0 else 0.0
        self.length = self.limit

    def s(self, t: float) -> float:
        t = min(max(t, 0.0), self.duration)
        return min(self.s0 + self.v0 * t - 0.5 * self.decel * t * t, self.limit)

    def v(self, t: float) -> float:
        return max(self.v0 - self.decel * t, 0.0) if 0 <= t < self.duration else 0.0


class Curve:
    """A path parameterised by length ``s`` in ``[0, length]``, giving a TCP pose (4x4, mm)."""

    length: float

    def pose(self, s: float) -> Matrix4:
        raise NotImplementedError


class JointCurve(Curve):
    """A straight line in (fake) joint space, mapped to TCP poses by ``forward``; ``s`` is in radians."""

    def __init__(self, q0: NDArray[np.float64], q1: NDArray[np.float64],
                 forward: Callable[[NDArray[np.float64]], Matrix4]) -> None:
        self._q0, self._q1 = np.asarray(q0, float), np.asarray(q1, float)
        self._forward = forward
        self.length = float(np.max(np.abs(self._q1 - self._q0)))

    def pose(self, s: float) -> Matrix4:
        f = min(max(s / self.length, 0.0), 1.0) if self.length > 0 else 1.0
        return self._forward(self._q0 + f * (self._q1 - self._q0))


class AnyLeg:
    """One stretch of a motion: ``duration`` s long, a TCP pose at each local time, and a way to stop."""

    duration: float

    def pose(self, local_t: float) -> Matrix4:
        raise NotImplementedError

    def stopped(self, local_t: float, decel: float) -> AnyLeg:
        """This leg brought to rest from ``local_t`` at ``decel`` along its own path (its time 0 is then)."""
        raise NotImplementedError


@dataclass
class Leg(AnyLeg):
    """One curve with its profile (joint moves)."""

    curve: Curve
    profile: Profile

    @property
    def duration(self) -> float:  # type: ignore[override]
        return self.profile.duration

    def pose(self, local_t: float) -> Matrix4:
        return self.curve.pose(self.profile.s(local_t))

    def stopped(self, local_t: float, decel: float) -> Leg:
        s0, v0 = self.profile.s(local_t), self.profile.v(local_t)
        return Leg(self.curve, Deceleration(s0, v0, max(decel, 1e-9), self.curve.length))


class TrajectoryLeg(AnyLeg):
    """A TCP trajectory (``mocks.trajectory``), optionally cut short at ``until`` s (a contact stops it)."""

    def __init__(self, trajectory: Trajectory, until: float | None = None) -> None:
        self.trajectory = trajectory
        self.duration = trajectory.duration_s if until is None else min(until, trajectory.duration_s)

    def pose(self, local_t: float) -> Matrix4:
        return self.trajectory.pose_at(min(local_t, self.duration))

    def stopped(self, local_t: float, decel: float) -> TrajectoryLeg:
        return TrajectoryLeg(self.trajectory.stopped(min(local_t, self.duration), decel))


class Motion:
    """A chain of legs started at simulated time ``t0``; ``T_flange_tcp`` is the TCP offset it moves."""

    def __init__(self, legs: Sequence[AnyLeg], t0: float, T_flange_tcp: Matrix4, kind: str) -> None:
        self.legs = list(legs)
        self.t0 = t0
        self.T_flange_tcp = np.array(T_flange_tcp, dtype=float)
        self.kind = kind
        self._ends = np.cumsum([leg.duration for leg in self.legs])

    @property
    def t_end(self) -> float:
        return self.t0 + float(self._ends[-1]) if len(self.legs) else self.t0

    def _locate(self, t: float) -> tuple[int, float]:
        dt = t - self.t0
        i = int(np.searchsorted(self._ends, dt, side="right"))
        if i >= len(self.legs):
            return len(self.legs) - 1, self.legs[-1].duration
        start = float(self._ends[i - 1]) if i > 0 else 0.0
        return i, dt - start

    def tcp_pose(self, t: float) -> Matrix4:
        i, local = self._locate(t)
        return self.legs[i].pose(local)

    def done(self, t: float) -> bool:
        return t >= self.t_end

    def stopped(self, t: float, decel: float) -> Motion:
        """This motion brought to rest from time ``t`` at deceleration ``decel`` along the current path."""
        i, local = self._locate(t)
        return Motion([self.legs[i].stopped(local, decel)], t, self.T_flange_tcp, self.kind + "+stop")


def linear_motion(start_tcp: Matrix4, targets: Sequence[tuple[Matrix4, float, float, float]], t0: float,
                  T_flange_tcp: Matrix4, limits: ToolLimits | None = None, blend_tolerance_mm: float = 0.0,
                  ) -> Motion:
    """TCP ``movel`` moves from ``start_tcp`` through ``targets`` = (pose, speed mm/s, accel mm/s², blend mm).

    Timed by ``mocks.trajectory.plan_trajectory``: blended waypoints are passed on the blend's parabola at
    the speed its curvature allows, the others stopped at.

    Raises:
        OverlappingBlendsError: a blend exceeds half of a segment it joins (beyond ``blend_tolerance_mm``).
    """
    waypoints = [Waypoint(np.asarray(T, dtype=float), float(v), float(a), float(r)) for T, v, a, r in targets]
    trajectory = plan_trajectory(np.asarray(start_tcp, dtype=float), waypoints, limits or ToolLimits(),
                                 blend_tolerance_mm=blend_tolerance_mm)
    return Motion([TrajectoryLeg(trajectory)], t0, T_flange_tcp, "linear")
