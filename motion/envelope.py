"""The safety envelope: where the tool may go, checked before any motion is commanded.

Two rules, both in the arm's base frame (mm):
- every checked point stays inside an axis-aligned box ``box_min_mm`` .. ``box_max_mm``;
- every checked point stays at least ``min_height_above_mat_mm`` above the mat's top surface, a plane
  through (0, 0, ``mat_top_z_mm``) with unit normal ``mat_normal`` (default base +Z; give the fitted
  normal when the mat is not level). The height may be negative to let the gun's jaws straddle a bar.

The checked points are the TCP and any points carried by the tool, given in the TCP frame (for the gun:
its tip, the flange at -260 mm along the tool z, a corner of the gun body...).

Why checking sampled points is enough: both rules are linear in the point, so the feasible set is
convex. A straight move with a fixed orientation moves every carried point on a straight segment, so
its two ends decide. When the orientation changes along the move (the controller interpolates the
rotation), carried points follow arcs: the segment is sampled so that no carried point moves more than
``sample_step_mm`` between samples, which bounds the arc's excursion from its chords by r*dtheta^2/8
(< 0.01 mm for 5 mm steps at r = 400 mm). A blended corner stays inside the convex hull of its
segments, so a path whose polyline passes also passes once blended.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp


class EnvelopeViolation(ValueError):
    """A target or a segment leaves the safety envelope; the message names it, the limit and by how much."""


_AXES = "xyz"


def _vec3(value: ArrayLike, name: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _check_transform(T: ArrayLike, label: str) -> NDArray[np.float64]:
    M = np.asarray(T, dtype=float)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise ValueError(f"{label}: pose must be a finite 4x4 transform, got shape {M.shape}")
    return M


@dataclass(frozen=True)
class SafetyEnvelope:
    """A box in the base frame plus a minimum height above the mat's top plane (all mm).

    Raises:
        ValueError: a value is not finite, the box is empty, the normal is zero or not pointing up,
            or ``sample_step_mm`` is not positive.
    """

    box_min_mm: tuple[float, float, float]
    box_max_mm: tuple[float, float, float]
    mat_top_z_mm: float
    min_height_above_mat_mm: float
    mat_normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    sample_step_mm: float = 5.0
    tool_points_tcp_mm: tuple[tuple[float, float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        lo, hi = _vec3(self.box_min_mm, "box_min_mm"), _vec3(self.box_max_mm, "box_max_mm")
        for k in range(3):
            if not lo[k] < hi[k]:
                raise ValueError(f"box_min_mm must be below box_max_mm on every axis; {_AXES[k]}: "
                                 f"{lo[k]} >= {hi[k]}")
        for name in ("mat_top_z_mm", "min_height_above_mat_mm", "sample_step_mm"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite, got {getattr(self, name)!r}")
        if self.sample_step_mm <= 0:
            raise ValueError(f"sample_step_mm must be positive, got {self.sample_step_mm}")
        normal = np.asarray(_vec3(self.mat_normal, "mat_normal"))
        length = float(np.linalg.norm(normal))
        if length < 1e-9 or normal[2] / length < 0.5:
            raise ValueError(f"mat_normal must point up (within 60 degrees of base +Z), got {self.mat_normal}")
        points = tuple(_vec3(p, "tool_points_tcp_mm entry") for p in self.tool_points_tcp_mm)
        object.__setattr__(self, "box_min_mm", lo)
        object.__setattr__(self, "box_max_mm", hi)
        object.__setattr__(self, "mat_normal", tuple(float(v) for v in normal / length))
        object.__setattr__(self, "tool_points_tcp_mm", points)
        object.__setattr__(self, "mat_top_z_mm", float(self.mat_top_z_mm))
        object.__setattr__(self, "min_height_above_mat_mm", float(self.min_height_above_mat_mm))

    # -- geometry -------------------------------------------------------------------------------
    def lowest_z_mm(self, xy_mm: ArrayLike) -> float:
        """The lowest base z the TCP may reach at a plan point under the height rule (mm)."""
        nx, ny, nz = self.mat_normal
        x, y = (float(v) for v in np.asarray(xy_mm, dtype=float)[:2])
        return self.mat_top_z_mm + (self.min_height_above_mat_mm - nx * x - ny * y) / nz

    def contains_xy(self, points_base_mm: ArrayLike) -> NDArray[np.bool_]:
        """Which (N, 2 or 3) base points lie within the box's x and y (a plan's first cut: the full check of
        every pose comes when it is planned)."""
        p = np.atleast_2d(np.asarray(points_base_mm, dtype=float))[:, :2]
        lo, hi = np.asarray(self.box_min_mm)[:2], np.asarray(self.box_max_mm)[:2]
        return np.asarray(np.all((p >= lo) & (p <= hi), axis=1))

    def height_above_mat_mm(self, points_base_mm: ArrayLike) -> NDArray[np.float64]:
        """Signed height (mm) of (N, 3) base points above the mat's top plane, along its normal."""
        p = np.atleast_2d(np.asarray(points_base_mm, dtype=float))
        return (p - np.array([0.0, 0.0, self.mat_top_z_mm])) @ np.asarray(self.mat_normal)

    def _carried(self, extra: ArrayLike | None) -> tuple[NDArray[np.float64], list[str]]:
        pts = [(0.0, 0.0, 0.0), *self.tool_points_tcp_mm]
        if extra is not None:
            pts += [tuple(p) for p in np.atleast_2d(np.asarray(extra, dtype=float))]
        names = ["TCP"] + [f"tool point {tuple(round(float(v), 1) for v in p)}" for p in pts[1:]]
        arr = np.asarray(pts, dtype=float)
        if arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
            raise ValueError("tool points must be finite (K, 3) coordinates in the TCP frame")
        return arr, names

    def _all_inside(self, points_base: NDArray[np.float64]) -> bool:
        """Whether every (N, 3) point is in the box and high enough over the mat (the fast path of a check)."""
        inside = np.all((points_base >= self.box_min_mm) & (points_base <= self.box_max_mm))
        return bool(inside) and bool(np.all(self.height_above_mat_mm(points_base) >= self.min_height_above_mat_mm))

    def _worst(self, points_base: NDArray[np.float64], names: list[str]) -> tuple[float, str] | None:
        """The largest violation among the points, as (amount mm, description), or None."""
        lo, hi = np.asarray(self.box_min_mm), np.asarray(self.box_max_mm)
        worst: tuple[float, str] | None = None
        for i, p in enumerate(points_base):
            for k in range(3):
                if p[k] < lo[k] and (worst is None or lo[k] - p[k] > worst[0]):
                    worst = (lo[k] - p[k], f"{names[i]} at {_fmt(p)} is {lo[k] - p[k]:.1f} mm below the "
                                           f"box's {_AXES[k]} min {lo[k]:.1f} mm")
                if p[k] > hi[k] and (worst is None or p[k] - hi[k] > worst[0]):
                    worst = (p[k] - hi[k], f"{names[i]} at {_fmt(p)} is {p[k] - hi[k]:.1f} mm beyond the "
                                           f"box's {_AXES[k]} max {hi[k]:.1f} mm")
            h = float(self.height_above_mat_mm(p)[0])
            short = self.min_height_above_mat_mm - h
            if short > 0 and (worst is None or short > worst[0]):
                worst = (short, f"{names[i]} at {_fmt(p)} is {h:.1f} mm above the mat, {short:.1f} mm "
                                f"under the minimum height {self.min_height_above_mat_mm:.1f} mm")
        return worst

    # -- checks ---------------------------------------------------------------------------------
    def check_pose(self, T_base_tcp: ArrayLike, label: str = "target",
                   tool_points_tcp_mm: ArrayLike | None = None) -> None:
        """Check a TCP pose and the carried points at it.

        Raises:
            EnvelopeViolation: a point is outside the box or too low over the mat (the worst one named).
            ValueError: the pose is not a finite 4x4 transform.
        """
        T = _check_transform(T_base_tcp, label)
        local, names = self._carried(tool_points_tcp_mm)
        worst = self._worst(local @ T[:3, :3].T + T[:3, 3], names)
        if worst is not None:
            raise EnvelopeViolation(f"{label}: {worst[1]}")

    def check_segment(self, T_a: ArrayLike, T_b: ArrayLike, label: str = "segment",
                      tool_points_tcp_mm: ArrayLike | None = None) -> None:
        """Check every point of the straight TCP move from ``T_a`` to ``T_b`` (rotation interpolated),
        for the TCP and every carried point.

        Raises:
            EnvelopeViolation: some point of the move leaves the envelope; the message gives the worst
                place (as a fraction of the move), the point, the limit and by how much.
            ValueError: a pose is not a finite 4x4 transform.
        """
        A, B = _check_transform(T_a, label), _check_transform(T_b, label)
        local, names = self._carried(tool_points_tcp_mm)
        rotations = Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]]))
        angle = float((rotations[0].inv() * rotations[1]).magnitude())
        if angle < 1e-9:
            fractions = np.array([0.0, 1.0])
        else:
            radius = float(np.max(np.linalg.norm(local, axis=1)))
            travel = float(np.linalg.norm(B[:3, 3] - A[:3, 3])) + angle * radius
            fractions = np.linspace(0.0, 1.0, max(2, int(np.ceil(travel / self.sample_step_mm)) + 1))
        slerp = Slerp([0.0, 1.0], rotations)
        R = slerp(fractions).as_matrix()
        t = (1.0 - fractions)[:, None] * A[:3, 3] + fractions[:, None] * B[:3, 3]
        samples = np.einsum("sij,kj->ski", R, local) + t[:, None, :]  # (samples, carried points, 3)
        if self._all_inside(samples.reshape(-1, 3)):
            return
        worst: tuple[float, str, float] | None = None
        for s, points in zip(fractions, samples, strict=True):
            found = self._worst(points, names)
            if found is not None and (worst is None or found[0] > worst[0]):
                worst = (found[0], found[1], float(s))
        if worst is not None:
            raise EnvelopeViolation(f"{label} (worst at {worst[2]:.0%} of the move): {worst[1]}")

    def check_path(self, waypoints: Sequence[Any], start: ArrayLike, label: str = "path",
                   tool_points_tcp_mm: ArrayLike | None = None) -> None:
        """Check a path of waypoints (anything with ``T_base_tcp``, or 4x4 arrays) from pose ``start``.

        Each segment is labelled with its index and the waypoint's ``purpose`` if it has one.

        Raises:
            EnvelopeViolation: the first segment that leaves the envelope, named.
            ValueError: a pose is not a finite 4x4 transform.
        """
        previous = _check_transform(start, f"{label} start")
        self.check_pose(previous, f"{label} start", tool_points_tcp_mm)
        for k, wp in enumerate(waypoints):
            T = getattr(wp, "T_base_tcp", wp)
            purpose = getattr(wp, "purpose", None)
            name = f"{label} waypoint {k}" + (f" ({purpose})" if purpose else "")
            self.check_segment(previous, T, name, tool_points_tcp_mm)
            previous = _check_transform(T, name)


def _fmt(p: NDArray[np.float64]) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in p) + ") mm"
