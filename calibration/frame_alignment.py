"""Where the board lies in the arm's base frame, from probe touches: T_base_board.

The operator (or the arm) touches known board points with the probe; the arm reports the probe TCP in
base. Two methods:

- ``align_three_point``: the paper's — the origin, a point on the board's +X axis, a point in its XY
  plane. Cheap, but every touch error goes straight into the frame (≈1.7 mm mean error at σ 0.3 mm
  with 400-500 mm legs, twice that with short legs).
- ``align_touches`` (default): a least-squares rigid fit (Kabsch/Umeyama, via scipy) over N ≥ 9
  touches, with leave-one-out residuals (each touch predicted by a fit without it: the honest error)
  and a scale diagnostic. A fit with free scale should give 1 within noise; a real departure means the
  board's square size is not what the software believes ("the square size looks wrong"). The scale is
  also the board's measured print scale (a print is off by up to ~0.2 %): it is metric, because the arm
  is, and the procedure uses it to make the board's PnP distances metric.
  Touches whose leave-one-out residual exceeds the limit (``calibration.touch_flags``: 3 robust RMS,
  at least 1 mm) are flagged, so that one slipped touch can be redone rather than hidden in the fit.

Units: mm. Board points are in the board frame (``calibration.board``), touches in base.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calibration.touch_flags import TouchFlags, flag_touches
from calibration.transforms import Matrix4, make_transform


class FrameAlignmentError(ValueError):
    """The touches cannot define the board frame (too few, coincident, collinear, mismatched)."""


class SquareSizeSuspect(FrameAlignmentError):
    """The touches fit the board only at a scale other than 1: the square size looks wrong."""


class TouchesFlagged(FrameAlignmentError):
    """Some touches' residuals exceed the limit; ``flagged`` holds their indices (0-based, worst first).
    Redo those touches (the others stand) before the fit is used."""

    def __init__(self, message: str, flagged: tuple[int, ...]) -> None:
        super().__init__(message)
        self.flagged = flagged


@dataclass(frozen=True)
class FrameAlignment:
    """T_base_board (4x4, mm) with its diagnostics.

    ``residuals_mm`` are the fit's residual distances per touch; ``loo_residuals_mm`` the distances from
    each touch to the prediction of a fit made without it. ``scale`` is the free-scale (Umeyama) fit's
    scale with its 1σ ``scale_std``; ``scale_suspect`` is set when |scale − 1| exceeds what noise
    explains; ``message`` says so in words. ``method`` is "kabsch" or "three_point". ``flags`` judges
    each touch's leave-one-out residual (``calibration.touch_flags``).
    """

    T_base_board: Matrix4
    residuals_mm: NDArray[np.float64]
    loo_residuals_mm: NDArray[np.float64]
    scale: float
    scale_std: float
    scale_suspect: bool
    method: str
    message: str = ""
    flags: TouchFlags = field(default_factory=lambda: TouchFlags(float("inf"), (), 0.0))

    @property
    def rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_mm**2)))

    @property
    def loo_rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.loo_residuals_mm**2))) if self.loo_residuals_mm.size else float("nan")


def _as_points(points: ArrayLike, name: str) -> NDArray[np.float64]:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise FrameAlignmentError(f"{name} must be (N, 3) points (or (N, 2) board xy), got shape {p.shape}")
    if p.shape[1] == 2:
        p = np.hstack([p, np.zeros((p.shape[0], 1))])
    if not np.all(np.isfinite(p)):
        raise FrameAlignmentError(f"{name} contains NaN or infinite values")
    return p


def _check_spread(points: NDArray[np.float64], name: str, min_extent_mm: float) -> None:
    centred = points - points.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    scale = np.sqrt(points.shape[0])
    if sv[0] / scale < min_extent_mm / 4:
        raise FrameAlignmentError(f"{name} are (nearly) coincident: spread {sv[0] / scale:.2f} mm")
    if sv[1] / scale < min_extent_mm / 4:
        raise FrameAlignmentError(
            f"{name} are (nearly) collinear: spread across the line {sv[1] / scale:.2f} mm; touch points "
            "spread over the whole board"
        )


def _umeyama(src: NDArray[np.float64], dst: NDArray[np.float64], with_scale: bool) -> tuple[Matrix4, float]:
    """dst ≈ s·R·src + t in least squares (Umeyama 1991). Returns (T with R,t; s)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    # scipy's align_vectors solves the same SVD problem (rotation taking a onto b), incl. reflections.
    rot, _ = Rotation.align_vectors(b, a)
    R = rot.as_matrix()
    s = float(np.sum(b * (a @ R.T)) / np.sum(a * a)) if with_scale else 1.0
    return make_transform(R, mu_d - s * R @ mu_s), s


def align_touches(
    board_points_mm: ArrayLike,
    touched_base_mm: ArrayLike,
    *,
    min_points: int = 9,
    probe_sigma_mm: float = 0.3,
    scale_k_sigma: float = 4.0,
    min_extent_mm: float = 20.0,
    raise_on_scale: bool = False,
    flag_k: float = 3.0,
    flag_floor_mm: float = 1.0,
) -> FrameAlignment:
    """Rigid least-squares T_base_board from N touches of known board points.

    ``probe_sigma_mm`` is the expected touch noise (1σ per axis); the scale diagnostic uses the larger of
    it and the fit's own residual noise. The scale is flagged when |scale − 1| > ``scale_k_sigma``·σ_scale.
    A touch is flagged when its leave-one-out residual exceeds max(``flag_k``·robust RMS, ``flag_floor_mm``);
    the fit is still returned (the caller decides: redo the touch, or refuse).

    Raises:
        FrameAlignmentError: fewer than ``min_points`` touches, mismatched arrays, or touches that are
            coincident or collinear.
        SquareSizeSuspect: only with ``raise_on_scale``, when the scale is flagged.
    """
    board = _as_points(board_points_mm, "board points")
    touched = _as_points(touched_base_mm, "touched points")
    if board.shape[0] != touched.shape[0]:
        raise FrameAlignmentError(f"{board.shape[0]} board points but {touched.shape[0]} touches")
    n = board.shape[0]
    if n < max(min_points, 3):
        raise FrameAlignmentError(f"frame alignment needs at least {max(min_points, 3)} touches, got {n}")
    _check_spread(board, "board points", min_extent_mm)
    _check_spread(touched, "touched points", min_extent_mm)

    T, _ = _umeyama(board, touched, with_scale=False)
    pred = board @ T[:3, :3].T + T[:3, 3]
    residuals = np.linalg.norm(pred - touched, axis=1)
    loo = np.empty(n)
    for i in range(n):
        keep = np.arange(n) != i
        Ti, _ = _umeyama(board[keep], touched[keep], with_scale=False)
        loo[i] = np.linalg.norm(Ti[:3, :3] @ board[i] + Ti[:3, 3] - touched[i])

    _, scale = _umeyama(board, touched, with_scale=True)
    dof = max(3 * n - 6, 1)
    sigma = max(probe_sigma_mm, float(np.sqrt(np.sum(residuals**2) / dof)))
    spread = float(np.sqrt(np.sum((board - board.mean(axis=0)) ** 2)))
    scale_std = sigma / spread
    suspect = abs(scale - 1.0) > scale_k_sigma * scale_std
    message = ""
    if suspect:
        message = (f"the square size looks wrong: measured scale {scale:.4f}x "
                   f"(±{scale_std:.4f}); check the board's square size")
        if raise_on_scale:
            raise SquareSizeSuspect(message)
    flags = flag_touches(loo, k=flag_k, floor_mm=flag_floor_mm)
    return FrameAlignment(T, residuals, loo, scale, scale_std, suspect, "kabsch", message, flags)


def align_three_point(
    origin_base_mm: ArrayLike,
    x_axis_base_mm: ArrayLike,
    xy_plane_base_mm: ArrayLike,
    *,
    origin_board_mm: tuple[float, float] = (0.0, 0.0),
    min_leg_mm: float = 20.0,
) -> FrameAlignment:
    """The paper's 3-point frame: origin touch, a touch further along board +X, a touch with board y > 0.

    ``origin_board_mm`` is the board (x, y) of the origin touch, if it is not the board origin.

    Raises:
        FrameAlignmentError: a leg is shorter than ``min_leg_mm`` or the three touches are collinear.
    """
    p0, p1, p2 = (np.asarray(p, dtype=float).reshape(3) for p in (origin_base_mm, x_axis_base_mm, xy_plane_base_mm))
    vx, vy = p1 - p0, p2 - p0
    for name, v in (("origin to +X", vx), ("origin to XY-plane", vy)):
        if np.linalg.norm(v) < min_leg_mm:
            raise FrameAlignmentError(f"3-point alignment: leg {name} is only {np.linalg.norm(v):.1f} mm "
                                      f"(need ≥ {min_leg_mm} mm)")
    z = np.cross(vx, vy)
    sin_angle = float(np.linalg.norm(z) / (np.linalg.norm(vx) * np.linalg.norm(vy)))
    if sin_angle < np.sin(np.radians(10.0)):
        raise FrameAlignmentError(
            f"3-point alignment: the three touches are (nearly) collinear "
            f"({np.degrees(np.arcsin(min(sin_angle, 1.0))):.1f}° between the legs, need ≥ 10°)")
    x = vx / np.linalg.norm(vx)
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    origin = p0 - R @ np.array([*origin_board_mm, 0.0])
    T = make_transform(R, origin)
    return FrameAlignment(T, np.zeros(3), np.zeros(0), 1.0, float("nan"), False, "three_point")
