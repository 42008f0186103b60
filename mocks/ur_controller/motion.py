"""The fake arm's motion model: straight TCP lines on trapezoidal speed profiles, and joint moves.

Units are the project's: mm, radians, seconds of simulated time. A motion is a chain of legs; each leg
is a curve parameterised by a length ``s`` and a speed profile ``s(t)``. A linear leg runs the TCP
along a polyline (several waypoints joined by blends become one leg that does not stop at them: the
blend is approximated by passing through the waypoint at speed). A joint leg interpolates the fake
joint vector. Stopping replaces the current leg's profile by a constant deceleration along the same
curve, which is how a UR ``stopl`` behaves.

Orientation is interpolated (slerp) across each polyline segment in step with its position. A segment
that only rotates is given an equivalent length of ``ROTATION_EQUIVALENT_MM`` per radian.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

Matrix4 = NDArray[np.float64]

ROTATION_EQUIVALENT_MM = 100.0  # a pure rotation of 1 rad takes as long as 100 mm of travel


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


class PolylineCurve(Curve):
    """TCP poses joined by straight segments; orientation slerps across each segment."""

    def __init__(self, poses: Sequence[Matrix4]) -> None:
        if len(poses) < 2:
            raise ValueError("a polyline needs at least two poses")
        self._poses = [np.asarray(p, dtype=float) for p in poses]
        self._slerps: list[Slerp] = []
        lengths = []
        for a, b in zip(self._poses[:-1], self._poses[1:], strict=True):
            rots = Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]]))
            self._slerps.append(Slerp([0.0, 1.0], rots))
            angle = (rots[0].inv() * rots[1]).magnitude()
            lengths.append(max(float(np.linalg.norm(b[:3, 3] - a[:3, 3])), angle * ROTATION_EQUIVALENT_MM))
        self._starts = np.concatenate([[0.0], np.cumsum(lengths)])
        self._lengths = lengths
        self.length = float(self._starts[-1])

    def pose(self, s: float) -> Matrix4:
        s = min(max(s, 0.0), self.length)
        i = int(np.searchsorted(self._starts, s, side="right") - 1)
        i = min(max(i, 0), len(self._lengths) - 1)
        seg = self._lengths[i]
        f = min(max((s - self._starts[i]) / seg, 0.0), 1.0) if seg > 0 else 1.0  # float error can leave [0, 1]
        a, b = self._poses[i], self._poses[i + 1]
        T = np.eye(4)
        T[:3, :3] = self._slerps[i]([f]).as_matrix()[0]
        T[:3, 3] = a[:3, 3] + f * (b[:3, 3] - a[:3, 3])
        return T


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


@dataclass
class Leg:
    """One curve with its profile."""

    curve: Curve
    profile: Profile


class Motion:
    """A chain of legs started at simulated time ``t0``; ``T_flange_tcp`` is the TCP offset it moves."""

    def __init__(self, legs: Sequence[Leg], t0: float, T_flange_tcp: Matrix4, kind: str) -> None:
        self.legs = list(legs)
        self.t0 = t0
        self.T_flange_tcp = np.array(T_flange_tcp, dtype=float)
        self.kind = kind
        self._ends = np.cumsum([leg.profile.duration for leg in self.legs])

    @property
    def t_end(self) -> float:
        return self.t0 + float(self._ends[-1]) if len(self.legs) else self.t0

    def _locate(self, t: float) -> tuple[int, float]:
        dt = t - self.t0
        i = int(np.searchsorted(self._ends, dt, side="right"))
        if i >= len(self.legs):
            return len(self.legs) - 1, self.legs[-1].profile.duration
        start = float(self._ends[i - 1]) if i > 0 else 0.0
        return i, dt - start

    def tcp_pose(self, t: float) -> Matrix4:
        i, local = self._locate(t)
        leg = self.legs[i]
        return leg.curve.pose(leg.profile.s(local))

    def done(self, t: float) -> bool:
        return t >= self.t_end

    def progress_index(self, t: float) -> int:
        """The index of the leg being executed at ``t``."""
        return self._locate(t)[0]

    def stopped(self, t: float, decel: float) -> Motion:
        """This motion brought to rest from time ``t`` at deceleration ``decel`` along the current curve."""
        i, local = self._locate(t)
        leg = self.legs[i]
        s0, v0 = leg.profile.s(local), leg.profile.v(local)
        return Motion([Leg(leg.curve, Deceleration(s0, v0, max(decel, 1e-9), leg.curve.length))],
                      t, self.T_flange_tcp, self.kind + "+stop")


def linear_motion(start_tcp: Matrix4, targets: Sequence[tuple[Matrix4, float, float, float]], t0: float,
                  T_flange_tcp: Matrix4) -> Motion:
    """TCP straight lines from ``start_tcp`` through ``targets`` = (pose, speed mm/s, accel mm/s², blend mm).

    Waypoints with a non-zero blend radius are passed through without stopping: consecutive segments
    joined by blends form one leg, run at the slowest speed and acceleration among them.
    """
    legs: list[Leg] = []
    run = [np.asarray(start_tcp, float)]
    speeds: list[float] = []
    accels: list[float] = []
    for k, (pose, speed, accel, blend) in enumerate(targets):
        run.append(np.asarray(pose, float))
        speeds.append(speed)
        accels.append(accel)
        last = k == len(targets) - 1
        if blend <= 0 or last:
            curve = PolylineCurve(run)
            legs.append(Leg(curve, Trapezoid(curve.length, min(speeds), min(accels))))
            run, speeds, accels = [run[-1]], [], []
    return Motion(legs, t0, T_flange_tcp, "linear")
