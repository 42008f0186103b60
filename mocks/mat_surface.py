"""The physical top surface of the simulated mat, for a tool descending onto it (touch-off).

A guarded move (``SimArm.move_until_contact``) stops where the tool's tip first meets something solid: the
top of a bar (a cylinder), the top of a clutter box, or the formwork. The tip is a ball of radius
``tip_radius_mm`` whose lowest point is the tool's TCP (a probe's ruby ball; a tying gun's rounded nose
shoe), so ``top_z_mm`` answers: at what height does that lowest point stop when the ball comes straight
down over (x, y)? For a zero radius it is the height of the surface under the point.

Frames: base (the query and the answer), the mat frame (``mocks.mat``: bars are horizontal in it). The
descent is along base -z, which is the mat's normal because the mat lies level (checked). mm.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibration.transforms import apply, invert
from mocks.mat import Mat


@runtime_checkable
class ContactSurface(Protocol):
    """Something a descending tool tip can land on."""

    def top_z_mm(self, xy_base_mm: ArrayLike, tip_radius_mm: float = 0.0) -> float:
        """Base-frame height (mm) at which the lowest point of a ball of ``tip_radius_mm`` coming straight
        down over ``xy_base_mm`` (2,) first touches; ``-inf`` if there is nothing under it."""
        ...


class MatSurface:
    """The top surface of a mat: its bars (every layer), its clutter boxes, and the formwork (z = 0).

    Raises:
        ValueError: the mat does not lie level in the base frame (its normal more than 0.5° off base z).
    """

    def __init__(self, mat: Mat) -> None:
        T = np.asarray(mat.T_base_mat, dtype=float)
        if T[2, 2] < np.cos(np.radians(0.5)):
            raise ValueError("the contact model needs a level mat (its z axis along base z)")
        self.mat = mat
        self._T_mat_base = invert(T)
        self._z0_base = float(T[2, 3])
        self._starts = np.array([b.start_mm for b in mat.bars], dtype=float).reshape(-1, 3)
        self._ends = np.array([b.end_mm for b in mat.bars], dtype=float).reshape(-1, 3)
        self._radii = np.array([b.diameter_mm / 2 for b in mat.bars], dtype=float)

    def top_z_mm(self, xy_base_mm: ArrayLike, tip_radius_mm: float = 0.0) -> float:
        xy = np.asarray(xy_base_mm, dtype=float).reshape(2)
        p = apply(self._T_mat_base, np.array([xy[0], xy[1], self._z0_base]))
        return self._z0_base + self.top_z_mat_mm(p[:2], tip_radius_mm)

    def top_z_mat_mm(self, xy_mat_mm: NDArray[np.float64], tip_radius_mm: float = 0.0) -> float:
        """The same in the mat frame: height above the formwork (mm) over mat-frame (x, y)."""
        rho = float(tip_radius_mm)
        best = 0.0  # the formwork
        if len(self._radii):
            a, b = self._starts[:, :2], self._ends[:, :2]
            ab = b - a
            t = np.clip(np.einsum("ij,ij->i", xy_mat_mm - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
            d = np.linalg.norm(a + t[:, None] * ab - xy_mat_mm, axis=1)
            reach = self._radii + rho
            hit = d < reach
            if np.any(hit):
                axis_z = self._starts[hit, 2] + t[hit] * (self._ends[hit, 2] - self._starts[hit, 2])
                best = max(best, float(np.max(axis_z + np.sqrt(reach[hit] ** 2 - d[hit] ** 2) - rho)))
        for box in self.mat.clutter:
            p = float(box.plan_distance_mm(xy_mat_mm[None, :])[0])
            if p <= rho:
                top = float(box.centre_mm[2] + box.size_mm[2])
                best = max(best, top + np.sqrt(max(rho**2 - p**2, 0.0)) - rho)
        return best
