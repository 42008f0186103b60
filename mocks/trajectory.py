"""How long a UR controller takes to run a path of ``movel`` waypoints, and where the TCP is meanwhile.

Why: the planner's own estimate (``motion.path_time``) cannot be its own judge. The simulated arm and
the fake UR controller time motion with this model instead, built the way a UR controller executes
``movel`` with blend radii, so that a blend radius, a corner or a rotation changes the time:

* **Segments** are straight TCP lines between waypoints (4x4 poses, mm). Orientation turns in step with
  the position (slerp along each segment), as ``movel`` does. Each segment runs at its waypoint's speed
  (mm/s) and acceleration (mm/s²), lowered where the tool's rotation would exceed ``ToolLimits``
  (rad/s, rad/s²). A segment that only rotates is timed on the angular limits alone.
* **Blends.** A waypoint with a blend radius r > 0 is not stopped at: the TCP leaves the first segment
  where it enters the sphere of radius r about the waypoint and joins the second where it leaves it
  (the controller's rule). A blend may use at most half of either segment it joins; more overlaps the
  next blend, and the controller stops the program: ``OverlappingBlendsError`` here (an excess within
  ``blend_tolerance_mm`` is clamped, for callers that must tolerate a client's rounding).
* **Through a blend** the TCP runs on the parabola (the quadratic Bézier from the entry point through the
  waypoint's corner to the exit point), with a constant tangential acceleration from its entry speed
  to its exit speed. At a constant speed b its acceleration is b² sin(φ/2) / r for a turn of φ (its
  curvature peaks mid-blend, where the speed along it dips to b cos(φ/2)), so the corner speed is capped
  by the acceleration limit, b ≤ sqrt(a r / sin(φ/2)): a smaller radius or a sharper corner is slower.
  What is left of the acceleration budget lets the speed change across the blend (from a slow segment
  into a fast one). The entry speed is capped by the first segment's speed, the exit by the second's.
  The orientation is blended the same way in the chart ``R = R_waypoint · exp(ψ)``, where both segments
  are linear in ψ, and held to the angular limits likewise.
* **Speeds between corners** come from a forward-backward pass (no line can change speed faster than
  its acceleration allows), then each straight piece gets the time-optimal profile between its entry
  and exit speed. At an exact stop (blend 0, the path's end) the arm is at rest: rest-to-rest runs.
  A single segment is the trapezoid t(d) = d/v + v/a (triangular, 2·sqrt(d/a), when short).
* **Stopping** (``Trajectory.stopped``, a UR ``stopl``) decelerates along the same path, never faster
  into a corner than the corner allows, and stops at the run's end at the latest.

Library: ``ruckig`` times the straight pieces (1-DOF, from an entry speed to an exit speed with speed
and acceleration limits, jerk unlimited, which is the trapezoid a UR ``movel`` runs). Why ruckig
rather than ``toppra``: the path here is lines and parabolic blends whose speed limits are known in
closed form, so what is left is many small time-optimal profiles with non-zero boundary speeds, which
ruckig solves analytically in microseconds; toppra would parametrise the whole path numerically on a
grid of points (milliseconds per path, and grid error at the corners), too slow for the simulator,
which calls this for every move. The model does not know the arm's joints: a pose the wrist cannot
reach at speed is not slowed (the sim's joint model may add that).

This module plans (the limits, the blends, the speeds at the corners); the segments' and blends'
geometry is ``mocks.trajectory_geometry``'s, the timed pieces and ``Trajectory`` ``mocks.timed_trajectory``'s.

Units: mm, rad, s; poses are 4x4 ``T_base_tcp`` in the base frame.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig
from ruckig import Trajectory as RuckigTrajectory

from mocks.timed_trajectory import Piece, Trajectory
from mocks.trajectory_geometry import EPS_MM, EPS_RAD, Blend, Line, Matrix4
from motion.waypoint import Waypoint

_SLACK = 1.0 - 1e-12  # boundary speeds kept a hair inside the reachable set, for the profile solver
_solver = threading.local()  # one ruckig solver and input per thread (the fake plans from several)


@dataclass(frozen=True)
class ToolLimits:
    """The tool's angular limits (rad/s, rad/s²), held besides each waypoint's linear speed and
    acceleration. The defaults are the simulated arm's."""

    angular_speed_rad_s: float = 1.0
    angular_accel_rad_s2: float = 2.0

    def __post_init__(self) -> None:
        for name in ("angular_speed_rad_s", "angular_accel_rad_s2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and positive, got {value!r}")


class OverlappingBlendsError(ValueError):
    """A blend radius exceeds half of a segment it joins: a UR controller stops the program (mm)."""

    def __init__(self, index: int, blend_mm: float, before_mm: float, after_mm: float) -> None:
        super().__init__(f"overlapping blends: the blend radius {blend_mm:.2f} mm at waypoint {index} exceeds "
                         f"half of an adjacent segment ({before_mm:.2f} mm before, {after_mm:.2f} mm after)")
        self.index = index
        self.blend_mm = blend_mm
        self.before_mm = before_mm
        self.after_mm = after_mm


# ----- timing a straight piece ---------------------------------------------------------------------------------
def _profile(length: float, v_in: float, v_out: float, v_max: float, a_max: float) -> RuckigTrajectory:
    """The time-optimal 1-DOF profile over ``length`` from ``v_in`` to ``v_out`` (ruckig, jerk unlimited)."""
    solver = getattr(_solver, "value", None)
    if solver is None:
        inp = InputParameter(1)
        inp.current_position = [0.0]
        inp.current_acceleration = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_jerk = [math.inf]
        solver = _solver.value = (Ruckig(1), inp)
    otg, inp = solver
    inp.current_velocity = [v_in]
    inp.target_position = [length]
    inp.target_velocity = [v_out]
    inp.max_velocity = [v_max]
    inp.max_acceleration = [a_max]
    out = RuckigTrajectory(1)
    result = otg.calculate(inp, out)
    if result not in (Result.Working, Result.Finished):
        raise ArithmeticError(f"ruckig found no profile over {length} from {v_in} to {v_out} "
                              f"(v_max {v_max}, a_max {a_max}): {result}")
    return out


# ----- planning -------------------------------------------------------------------------------------------------
def _checked(waypoints: Sequence[Waypoint]) -> None:
    for k, w in enumerate(waypoints):
        T = np.asarray(w.T_base_tcp, dtype=float)
        if T.shape != (4, 4) or not math.isfinite(float(T.sum())):
            raise ValueError(f"waypoint {k}: T_base_tcp must be a finite 4x4 transform")
        if not (math.isfinite(w.speed_mm_s) and w.speed_mm_s > 0 and math.isfinite(w.accel_mm_s2)
                and w.accel_mm_s2 > 0):
            raise ValueError(f"waypoint {k}: speed and acceleration must be finite and positive, got "
                             f"{w.speed_mm_s}, {w.accel_mm_s2}")
        if not (math.isfinite(w.blend_mm) and w.blend_mm >= 0):
            raise ValueError(f"waypoint {k}: blend radius must be finite and non-negative, got {w.blend_mm}")


def fitted_blends(T_start: Matrix4, waypoints: Sequence[Waypoint], blend_tolerance_mm: float = 0.0) -> list[float]:
    """The blend radius (mm) the controller runs at each waypoint: the last is 0 (the path ends at rest).

    Raises:
        OverlappingBlendsError: a blend exceeds half of an adjacent segment by more than ``blend_tolerance_mm``.
    """
    points = [np.asarray(T_start, dtype=float)[:3, 3], *(np.asarray(w.T_base_tcp, dtype=float)[:3, 3]
                                                          for w in waypoints)]
    return _fit(waypoints, [math.dist(a, b) for a, b in itertools.pairwise(points)], blend_tolerance_mm)


def _fit(waypoints: Sequence[Waypoint], lengths: list[float], blend_tolerance_mm: float) -> list[float]:
    blends = []
    for k, w in enumerate(waypoints):
        if k == len(waypoints) - 1 or w.blend_mm <= 0:
            blends.append(0.0)
            continue
        limit = 0.5 * min(lengths[k], lengths[k + 1])
        if w.blend_mm > limit + blend_tolerance_mm:
            raise OverlappingBlendsError(k, w.blend_mm, lengths[k], lengths[k + 1])
        blends.append(min(w.blend_mm, limit))
    return blends


def plan_trajectory(T_start: Matrix4, waypoints: Sequence[Waypoint], limits: ToolLimits = ToolLimits(), *,
                    blend_tolerance_mm: float = 0.0) -> Trajectory:
    """The trajectory a UR controller runs for ``movel`` to each waypoint in turn from ``T_start``.

    ``T_start`` and each ``Waypoint.T_base_tcp`` are 4x4 poses (mm, base frame); each waypoint's speed
    (mm/s) and acceleration (mm/s²) govern the segment that ends there, and its blend radius (mm) the
    corner there (0: stop exactly; the last waypoint always stops). ``purpose`` is ignored.

    Raises:
        ValueError: a pose is not a finite 4x4, a speed or acceleration not positive, a blend negative.
        OverlappingBlendsError: a blend exceeds half of an adjacent segment (the controller would stop
            the program); beyond ``blend_tolerance_mm`` only, a smaller excess is clamped.
    """
    T0 = np.asarray(T_start, dtype=float)
    if T0.shape != (4, 4) or not np.all(np.isfinite(T0)):
        raise ValueError("T_start must be a finite 4x4 transform")
    _checked(waypoints)
    if not waypoints:
        return Trajectory([], T0, T0)
    poses = [T0.copy(), *(np.array(w.T_base_tcp, dtype=float) for w in waypoints)]  # copies: kept by the pieces
    lines = [Line(a, b) for a, b in itertools.pairwise(poses)]
    blends = _fit(waypoints, [line.length for line in lines], blend_tolerance_mm)
    w_speed = limits.angular_speed_rad_s
    w_accel = limits.angular_accel_rad_s2
    # Each segment's limits on its own progress (mm, or rad when it only rotates).
    v_max: list[float] = []
    a_max: list[float] = []
    for line, w in zip(lines, waypoints, strict=True):
        if line.pure_rotation:
            v_max.append(w_speed)
            a_max.append(w_accel)
        elif line.angle > EPS_RAD:
            v_max.append(min(w.speed_mm_s, w_speed * line.length / line.angle))
            a_max.append(min(w.accel_mm_s2, w_accel * line.length / line.angle))
        else:
            v_max.append(w.speed_mm_s)
            a_max.append(w.accel_mm_s2)
    pieces: list[Piece] = []
    start = 0
    run = 0
    for k in range(len(lines)):
        if blends[k] > 0.0 and k < len(lines) - 1:
            continue
        pieces += _plan_run(lines, waypoints, blends, v_max, a_max, poses, start, k, run, w_accel)
        start = k + 1
        run += 1
    return Trajectory(pieces, T0, poses[-1])


def _blend_constraints(before: Line, after: Line, r: float, accel: float,
                       w_accel: float) -> list[tuple[float, float]]:
    """The blend's limits as pairs (A, q): |tangential accel| + speed² · q <= A, in progress units.

    On the parabola the TCP's acceleration is rho'' p' + rho'^2 p'' with |p'| <= 1 and |p''| = sin(phi/2)/r,
    so the linear limit is (accel, sin(phi/2)/r). The orientation, blended the same way in its chart, gives
    (w_accel/k, |k2 - k1|/(2 r k)) where k is the larger rotation per mm of the two segments.
    """
    sin_half = math.sqrt(max((1.0 - float(before.u @ after.u)) / 2.0, 0.0))
    constraints = [(accel, sin_half / r)]
    k1, k2 = before.w / before.length, after.w / after.length
    k = max(math.sqrt(float(k1 @ k1)), math.sqrt(float(k2 @ k2)))
    if k > 1e-15:
        dk = k2 - k1
        constraints.append((w_accel / k, math.sqrt(float(dk @ dk)) / (2.0 * r * k)))
    return constraints


def _blend_exit(constraints: list[tuple[float, float]], r: float, v: float) -> float:
    """The fastest speed at one end of a blend of radius ``r`` given speed ``v`` at the other (constant
    tangential acceleration across it, which gives |accel| = |x² - v²| / 4r)."""
    return min(math.sqrt((4.0 * r * A + v * v) / (1.0 + 4.0 * r * q)) for A, q in constraints)


def _plan_run(lines: list[Line], waypoints: Sequence[Waypoint], blends: list[float], v_max: list[float],
              a_max: list[float], poses: list[Matrix4], first: int, last: int, run: int,
              w_accel: float) -> list[Piece]:
    """The pieces of segments ``first..last``, joined by blends, from rest to rest.

    Speeds are fixed at each blend's entry and exit: capped by both segments' speeds and by the blend's
    curvature, then lowered by a forward pass (what the arm can reach accelerating from rest) and a
    backward one (what it can still brake from). Lines between blends get ruckig's time-optimal profile.
    """
    m = last - first + 1
    r_in = [blends[first + j - 1] if j > 0 else 0.0 for j in range(m)]
    r_out = [blends[first + j] if j < m - 1 else 0.0 for j in range(m)]
    straight = [max(lines[first + j].rho_length - r_in[j] - r_out[j], 0.0) for j in range(m)]
    constraints = []
    enter, leave = [], []
    for j in range(m - 1):
        k = first + j
        r = blends[k]
        c = _blend_constraints(lines[k], lines[k + 1], r,
                               min(waypoints[k].accel_mm_s2, waypoints[k + 1].accel_mm_s2), w_accel)
        constraints.append(c)
        cap = min(math.sqrt(A / q) if q > 0 else math.inf for A, q in c)
        enter.append(min(v_max[k], cap))
        leave.append(min(v_max[k + 1], cap))
    speed = 0.0
    for j in range(m - 1):
        enter[j] = min(enter[j], math.sqrt(speed**2 + 2.0 * a_max[first + j] * straight[j]) * _SLACK)
        leave[j] = min(leave[j], _blend_exit(constraints[j], r_out[j], enter[j]) * _SLACK)
        speed = leave[j]
    speed = 0.0
    for j in range(m - 2, -1, -1):
        leave[j] = min(leave[j], math.sqrt(speed**2 + 2.0 * a_max[first + j + 1] * straight[j + 1]) * _SLACK)
        enter[j] = min(enter[j], _blend_exit(constraints[j], r_out[j], leave[j]) * _SLACK)
        speed = enter[j]
    pieces: list[Piece] = []
    for j in range(m):
        k = first + j
        line = lines[k]
        v_in = leave[j - 1] if j > 0 else 0.0
        v_out = enter[j] if j < m - 1 else 0.0
        if straight[j] > EPS_MM:
            profile = _profile(straight[j], v_in, v_out, v_max[k], a_max[k])
            cap = w_accel * line.length / line.angle if not line.pure_rotation and line.angle > EPS_RAD else math.inf
            pieces.append(Piece(line, r_in[j], straight[j], float(profile.duration), run, k, profile=profile,
                                 angular_decel_cap=cap))
        if j < m - 1:
            r = r_out[j]
            e, x = enter[j], leave[j]
            blend = Blend(line, lines[k + 1], poses[k + 1][:3, 3], poses[k + 1][:3, :3], r)
            pieces.append(Piece(blend, 0.0, 2.0 * r, 4.0 * r / (e + x), run, k + 1, v0=e,
                                 acc=(x * x - e * e) / (4.0 * r)))
    return pieces


def duration_s(T_start: Matrix4, waypoints: Sequence[Waypoint], limits: ToolLimits = ToolLimits(), *,
               blend_tolerance_mm: float = 0.0) -> float:
    """How long (s) ``plan_trajectory(T_start, waypoints, limits)`` runs, for callers that need only that.

    Raises:
        ValueError, OverlappingBlendsError: as ``plan_trajectory``.
    """
    return plan_trajectory(T_start, waypoints, limits, blend_tolerance_mm=blend_tolerance_mm).duration_s


__all__ = ["OverlappingBlendsError", "ToolLimits", "Trajectory", "duration_s", "fitted_blends", "plan_trajectory"]
