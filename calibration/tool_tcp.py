"""A tool's TCP from touches of one fixed point at several orientations (the method of UR's TCP wizard).

The tool's tip (the gun's nose, the probe's ball) is brought to one fixed, pointed mark in the cell from
N ≥ 4 orientations; each touch gives the flange pose (R_i, p_i) the arm reports. The tip's offset t in
the flange frame and the mark's position P in base satisfy R_i·t + p_i = P for every touch: 3N linear
equations in 6 unknowns, solved by least squares. The orientations must differ about at least two
axes (tilts in different directions), or t along the common axis is not determined; ``calibrate_tcp``
refuses such a set. Each touch's leave-one-out residual is reported and judged (``touch_flags``).

Optionally, touches of the same mark with a tool whose offset is known (the probe, tool-down) add the
mark's position directly: ``anchor_points_base_mm`` (each an observation of P with the anchor's own
noise). That ties t to the probe's frame at the working orientation, where the arm's kinematic error
at the mark is common to both tools and cancels.

The method measures the TCP's position only; the tool's orientation is kept from its drawing.
Frames: base, flange; mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calibration.touch_flags import TouchFlags, flag_touches
from calibration.transforms import Matrix4, make_transform


class TcpCalibrationError(ValueError):
    """The touches cannot determine the TCP (too few, too little rotation, malformed)."""


class TcpTouchFlagged(TcpCalibrationError):
    """A touch's residual exceeds the limit: redo that touch (it is named) before the TCP is used."""

    def __init__(self, message: str, flagged: tuple[int, ...]) -> None:
        super().__init__(message)
        self.flagged = flagged


@dataclass(frozen=True)
class TcpFit:
    """The measured TCP offset and the fixed mark.

    ``t_flange_mm`` (3,): the tip in the flange frame; ``point_base_mm`` (3,): the mark in base;
    ``residuals_mm`` (N,): |R_i·t + p_i − P| per tool touch; ``loo_residuals_mm`` (N,): the same against
    a fit without that touch; ``flags``: touches beyond the limit; ``std_mm`` (3,): the 1σ uncertainty of
    t from the residual noise; ``tilt_spread_deg``: the largest angle between two touches' tool axes.
    """

    t_flange_mm: NDArray[np.float64]
    point_base_mm: NDArray[np.float64]
    residuals_mm: NDArray[np.float64]
    loo_residuals_mm: NDArray[np.float64]
    flags: TouchFlags
    std_mm: NDArray[np.float64]
    tilt_spread_deg: float

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_mm**2)))

    def T_flange_tool(self, T_flange_tool_drawing: ArrayLike) -> Matrix4:
        """The tool transform: the drawing's orientation with the measured position (4x4, mm)."""
        T = np.array(T_flange_tool_drawing, dtype=float)
        return make_transform(T[:3, :3], self.t_flange_mm)

    def as_dict(self) -> dict[str, object]:
        return {"t_flange_mm": self.t_flange_mm.tolist(), "point_base_mm": self.point_base_mm.tolist(),
                "touches": int(self.residuals_mm.size), "rms_mm": self.rms_mm,
                "residuals_mm": self.residuals_mm.tolist(), "loo_residuals_mm": self.loo_residuals_mm.tolist(),
                "limit_mm": self.flags.limit_mm, "flagged": [i + 1 for i in self.flags.flagged],
                "std_mm": self.std_mm.tolist(), "tilt_spread_deg": self.tilt_spread_deg}


def _poses(T_base_flange: Sequence[ArrayLike]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    T = np.asarray([np.asarray(x, dtype=float) for x in T_base_flange])
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise TcpCalibrationError(f"expected a list of 4x4 flange poses, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise TcpCalibrationError("a flange pose contains NaN or infinite values")
    return T[:, :3, :3], T[:, :3, 3]


def _solve(R: NDArray[np.float64], p: NDArray[np.float64], anchors: NDArray[np.float64], anchor_weight: float
           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Least squares for (t, P); returns t, P and the inverse normal matrix (6x6)."""
    n = len(R)
    rows = [np.hstack([R[i], -np.eye(3)]) for i in range(n)]
    rhs = [-p[i] for i in range(n)]
    for a in anchors:
        rows.append(np.hstack([np.zeros((3, 3)), anchor_weight * np.eye(3)]))
        rhs.append(anchor_weight * a)
    A = np.vstack(rows)
    b = np.concatenate(rhs)
    N = A.T @ A
    x = np.linalg.solve(N, A.T @ b)
    return x[:3], x[3:], np.linalg.inv(N)


def calibrate_tcp(T_base_flange: Sequence[ArrayLike], *, anchor_points_base_mm: ArrayLike | None = None,
                  anchor_sigma_mm: float = 0.3, touch_sigma_mm: float = 0.3, min_touches: int = 4,
                  min_tilt_spread_deg: float = 15.0, flag_k: float = 3.0, flag_floor_mm: float = 1.0) -> TcpFit:
    """The tip offset t (flange frame) and the mark P (base) from flange poses touching one mark.

    ``anchor_points_base_mm`` (M, 3): the mark as touched by a known tool (optional), weighted by
    ``touch_sigma_mm / anchor_sigma_mm`` against the tool touches.

    Raises:
        TcpCalibrationError: fewer than ``min_touches`` poses, malformed poses, or orientations whose
            tool axes spread less than ``min_tilt_spread_deg`` or turn about one axis only (t would be
            undetermined along it).
    """
    R, p = _poses(T_base_flange)
    n = len(R)
    if n < min_touches:
        raise TcpCalibrationError(f"the TCP needs at least {min_touches} touches of the mark, got {n}")
    anchors = (np.zeros((0, 3)) if anchor_points_base_mm is None
               else np.asarray(anchor_points_base_mm, float).reshape(-1, 3))
    if not np.all(np.isfinite(anchors)):
        raise TcpCalibrationError("an anchor touch contains NaN or infinite values")
    axes = R[:, :, 2]
    cosines = np.clip(axes @ axes.T, -1.0, 1.0)
    spread = float(np.degrees(np.arccos(cosines.min())))
    if spread < min_tilt_spread_deg:
        raise TcpCalibrationError(f"the touches' tool axes spread only {spread:.1f}°; tilt the tool by at least "
                                  f"{min_tilt_spread_deg:.0f}° between touches, in different directions")
    rel = Rotation.from_matrix(R[0].T @ R).as_rotvec()
    sv = np.linalg.svd(rel - rel.mean(axis=0), compute_uv=False) / np.sqrt(n)
    if len(sv) < 2 or np.degrees(sv[1]) < 2.0:
        raise TcpCalibrationError("the touches turn the tool about one axis only; tilt it in at least two "
                                  "different directions")
    weight = touch_sigma_mm / max(anchor_sigma_mm, 1e-6)
    t, P, cov = _solve(R, p, anchors, weight)
    resid = np.linalg.norm(np.einsum("nij,j->ni", R, t) + p - P, axis=1)
    loo = np.empty(n)
    for i in range(n):
        keep = np.arange(n) != i
        ti, Pi, _ = _solve(R[keep], p[keep], anchors, weight)
        loo[i] = np.linalg.norm(R[i] @ ti + p[i] - Pi)
    dof = max(3 * n + 3 * len(anchors) - 6, 1)
    sigma = max(float(np.sqrt(np.sum(resid**2) / dof)), touch_sigma_mm / 3)
    std = sigma * np.sqrt(np.diag(cov)[:3])
    flags = flag_touches(loo, k=flag_k, floor_mm=flag_floor_mm)
    return TcpFit(t, P, resid, loo, flags, std, spread)


def tcp_touch_orientations(tilt_deg: float = 30.0, directions: int = 6, yaw_deg: float = 0.0,
                           roll_steps_deg: Sequence[float] = (0.0, 90.0, -90.0)) -> list[NDArray[np.float64]]:
    """Tool orientations (3x3, base frame) for the touches: tool-down at a few turns about the vertical,
    then tilted by ``tilt_deg`` towards ``directions`` evenly spread azimuths (each turned in yaw too),
    so the set rotates about several axes. Tool z points down (into the mark) in every one."""
    down = np.diag([1.0, -1.0, -1.0])  # tool z along base −z, tool x along base x
    out = [Rotation.from_euler("z", np.radians(yaw_deg + r)).as_matrix() @ down for r in roll_steps_deg]
    for k in range(directions):
        az = 2 * np.pi * k / directions
        axis = np.array([-np.sin(az), np.cos(az), 0.0])  # tilting about it leans the tool towards az
        lean = Rotation.from_rotvec(np.radians(tilt_deg) * axis).as_matrix()
        turn = Rotation.from_euler("z", np.radians(yaw_deg + (60.0 if k % 2 else -60.0))).as_matrix()
        out.append(lean @ turn @ down)
    return out


__all__ = ["TcpCalibrationError", "TcpFit", "TcpTouchFlagged", "calibrate_tcp", "tcp_touch_orientations"]
