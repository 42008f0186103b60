"""A planned path timed against the clock: its pieces (``Piece``, a stretch of one segment or blend
timed by a ruckig profile or at constant acceleration) and the ``Trajectory`` they make, which tells
the TCP's pose, speeds and segment at any time and can be brought to rest along its path (a UR
``stopl``). ``mocks.trajectory`` plans the pieces.

Units: mm, rad, s; poses are 4x4 ``T_base_tcp`` in the base frame.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from ruckig import Trajectory as RuckigTrajectory

from mocks.trajectory_geometry import Blend, Geometry, Matrix4, Vector3


# ----- timing: progress along a piece against time --------------------------------------------------------------
class Piece:
    """A stretch of one geometry, ``rho0 .. rho0 + span``, timed from ``t0`` for ``duration`` s.

    Timed either by a ruckig profile (``profile``) or at constant acceleration from ``v0`` (``acc``).
    ``run`` numbers the rest-to-rest run it belongs to; ``segment`` the waypoint it heads for.
    """

    __slots__ = ("acc", "angular_decel_cap", "duration", "geom", "profile", "rho0", "run", "segment", "span", "t0",
                 "v0")

    def __init__(self, geom: Geometry, rho0: float, span: float, duration: float, run: int, segment: int, *,
                 profile: RuckigTrajectory | None = None, v0: float = 0.0, acc: float = 0.0,
                 angular_decel_cap: float = math.inf) -> None:
        self.geom, self.rho0, self.span, self.duration = geom, rho0, span, duration
        self.run, self.segment = run, segment
        self.profile, self.v0, self.acc = profile, v0, acc
        self.angular_decel_cap = angular_decel_cap  # progress/s² at which the tool's rotation hits its limit
        self.t0 = 0.0

    def end_pose(self) -> Matrix4:
        T = np.eye(4)
        rho = self.rho0 + self.span
        T[:3, :3] = self.geom.rotation(rho)
        T[:3, 3] = self.geom.position(rho)
        return T

    def progress(self, tau: float) -> tuple[float, float]:
        """(rho, drho/dt) at ``tau`` s into the piece (clamped to the piece)."""
        tau = min(max(tau, 0.0), self.duration)
        if self.profile is not None:
            p, v, _ = self.profile.at_time(tau)
            return self.rho0 + min(max(p[0], 0.0), self.span), max(v[0], 0.0)
        return (self.rho0 + min(self.v0 * tau + 0.5 * self.acc * tau * tau, self.span),
                max(self.v0 + self.acc * tau, 0.0))

    def exit_speed(self) -> float:
        return self.progress(self.duration)[1]

# ----- the trajectory ---------------------------------------------------------------------------------------------
class Trajectory:
    """A time-parametrised TCP trajectory from ``T_start``; time 0 is its start (s).

    Before 0 it is at its start, after ``duration_s`` at its end, at rest.
    """

    def __init__(self, pieces: list[Piece], T_start: Matrix4, T_end: Matrix4) -> None:
        t = 0.0
        for piece in pieces:
            piece.t0 = t
            t += piece.duration
        self._pieces = pieces
        self._starts = [p.t0 for p in pieces]
        self.duration_s = t
        self.T_start = np.array(T_start, dtype=float)
        self.T_end = np.array(T_end, dtype=float)

    def _index(self, t: float) -> int | None:
        if not self._pieces or t >= self.duration_s or t <= 0.0:
            return None
        return max(bisect.bisect_right(self._starts, t) - 1, 0)

    def _locate(self, t: float) -> tuple[Piece, float] | None:
        i = self._index(t)
        if i is None:
            return None
        piece = self._pieces[i]
        return piece, t - piece.t0

    def pose_at(self, t: float) -> Matrix4:
        """The TCP pose (4x4, mm) at ``t`` s."""
        found = self._locate(t)
        if found is None:
            return (self.T_start if t <= 0.0 else self.T_end).copy()
        piece, tau = found
        rho, _ = piece.progress(tau)
        T = np.eye(4)
        T[:3, :3] = piece.geom.rotation(rho)
        T[:3, 3] = piece.geom.position(rho)
        return T

    def position_at(self, t: float) -> Vector3:
        """The TCP position (mm) at ``t`` s."""
        found = self._locate(t)
        if found is None:
            return (self.T_start if t <= 0.0 else self.T_end)[:3, 3].copy()
        piece, tau = found
        return piece.geom.position(piece.progress(tau)[0])

    def speed_at(self, t: float) -> float:
        """The TCP's linear speed (mm/s) at ``t`` s."""
        found = self._locate(t)
        if found is None:
            return 0.0
        piece, tau = found
        rho, rho_dot = piece.progress(tau)
        return rho_dot * piece.geom.linear_rate(rho)

    def velocity_at(self, t: float) -> Vector3:
        """The TCP's linear velocity (mm/s, base frame) at ``t`` s."""
        found = self._locate(t)
        if found is None:
            return np.zeros(3)
        piece, tau = found
        rho, rho_dot = piece.progress(tau)
        return piece.geom.heading(rho) * (rho_dot * piece.geom.linear_rate(rho))

    def angular_speed_at(self, t: float) -> float:
        """The tool's angular speed (rad/s) at ``t`` s."""
        found = self._locate(t)
        if found is None:
            return 0.0
        piece, tau = found
        rho, rho_dot = piece.progress(tau)
        return rho_dot * piece.geom.angular_rate(rho)

    def segment_at(self, t: float) -> int:
        """The index of the waypoint the TCP is heading for at ``t`` s (a blend counts for the next one)."""
        found = self._locate(t)
        if found is None:
            return 0 if t <= 0.0 or not self._pieces else self._pieces[-1].segment
        return found[0].segment

    def stopped(self, t: float, decel_mm_s2: float) -> Trajectory:
        """This trajectory brought to rest from ``t`` s along the same path (a UR ``stopl``); its time 0 is ``t``.

        The deceleration is ``decel_mm_s2`` (progress units per s², rad/s² on a segment that only rotates),
        lowered where the tool's rotation would exceed the angular limit the plan used, and raised where
        that is needed to enter an upcoming blend no faster than the plan did or to stop by the end of
        the current run (the next exact stop), which the arm never passes.
        """
        here = self.pose_at(t)
        i = self._index(t)
        if i is None:
            return Trajectory([], here, here)
        piece = self._pieces[i]
        rho, speed = piece.progress(t - piece.t0)
        if speed <= 0.0:
            return Trajectory([], here, here)
        ahead = [(piece, rho)] + [(p, p.rho0) for p in self._pieces[i + 1:] if p.run == piece.run]
        decel = min([decel_mm_s2, *(p.angular_decel_cap for p, _ in ahead)])
        needed = 0.0
        distance = 0.0
        for k, (p, start) in enumerate(ahead):
            if k > 0 and isinstance(p.geom, Blend):
                cap = p.v0
                needed = max(needed, (speed**2 - cap**2) / (2.0 * distance) if distance > 0 else math.inf)
            distance += p.rho0 + p.span - start
        needed = max(needed, speed**2 / (2.0 * distance) if distance > 0 else math.inf)
        decel = max(decel, needed)
        if not math.isfinite(decel) or decel <= 0.0:
            return Trajectory([], here, here)
        pieces: list[Piece] = []
        v = speed
        for p, start in ahead:
            span = p.rho0 + p.span - start
            reach = v * v / (2.0 * decel)
            if reach <= span:
                pieces.append(Piece(p.geom, start, reach, v / decel, p.run, p.segment, v0=v, acc=-decel))
                break
            v_exit = math.sqrt(max(v * v - 2.0 * decel * span, 0.0))
            pieces.append(Piece(p.geom, start, span, (v - v_exit) / decel, p.run, p.segment, v0=v, acc=-decel))
            v = v_exit
        return Trajectory(pieces, here, pieces[-1].end_pose() if pieces else here)


__all__ = ["Piece", "Trajectory"]
