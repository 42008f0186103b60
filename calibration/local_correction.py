"""A local correction of the vision's tie points, from probe touches at the mat's crossings.

The hand-eye is measured above the board, from poses unlike the job's; the arm's kinematic error (0.3-1 mm,
varying over the workspace and with the wrist's turn) is not the same at the camera's stations as at the
tool on the mat, and the hand-eye's own residual turns with the camera. Both show, as a near-constant
offset over the mat, between where the vision puts a crossing (seen from a job station) and where the
probe finds it (tool-down on the mat, like the gun when it ties). This module fits that offset, and its
gradient over the mat when the touches show one, and applies it to the vision's points.

Its honesty comes from leave-one-out: each touch's error is judged against a correction fitted without
it, so the validation figure is what an unseen crossing would show. The gradient is kept only when it
beats the constant by a clear margin in that figure.

Units: mm; points in the base frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray


class LocalCorrectionError(ValueError):
    """The touches cannot give a correction (too few, mismatched, or malformed), or a stored one is bad."""


@dataclass(frozen=True, eq=False)
class LocalCorrection:
    """corrected = point + offset + G · (xy − origin): ``offset_mm`` (3,); ``gradient`` (3, 2) per mm of base
    x and y (zeros for a constant correction); ``origin_xy_mm`` (2,) where the offset holds; ``touches``
    how many it came from; ``loo_rms_mm``/``loo_max_mm`` the leave-one-out figures it was chosen on."""

    offset_mm: tuple[float, float, float]
    gradient: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = ((0.0, 0.0),) * 3
    origin_xy_mm: tuple[float, float] = (0.0, 0.0)
    touches: int = 0
    loo_rms_mm: float = float("nan")
    loo_max_mm: float = float("nan")
    camera_yaw_rad: float | None = None
    """The camera's yaw about base z in the frames the correction was fitted on. What it removes turns with
    the camera (a hand-eye or depth residual is fixed to the camera, not to the base), so a frame taken at
    another yaw gets the correction turned by as much. None: applied as it is, whatever the camera's yaw."""

    def __post_init__(self) -> None:
        values = [*self.offset_mm, *np.ravel(self.gradient), *self.origin_xy_mm]
        if len(self.offset_mm) != 3 or np.shape(self.gradient) != (3, 2) or len(self.origin_xy_mm) != 2:
            raise LocalCorrectionError("local correction: offset (3), gradient (3x2), origin (2) expected")
        if not all(np.isfinite(v) for v in values):
            raise LocalCorrectionError("local correction: every number must be finite")

    @property
    def is_constant(self) -> bool:
        return not np.any(np.asarray(self.gradient))

    @property
    def magnitude_mm(self) -> float:
        return float(np.linalg.norm(self.offset_mm))

    def apply(self, points_base_mm: ArrayLike, camera_yaw_rad: float | None = None) -> NDArray[np.float64]:
        """(N, 3) or (3,) vision points in base, corrected; ``camera_yaw_rad``: the yaw of the camera that
        saw them (turns the correction when it was fitted at another one)."""
        p = np.asarray(points_base_mm, dtype=float)
        flat = p.reshape(-1, 3)
        dxy = flat[:, :2] - np.asarray(self.origin_xy_mm)
        delta = np.asarray(self.offset_mm) + dxy @ np.asarray(self.gradient).T
        if self.camera_yaw_rad is not None and camera_yaw_rad is not None:
            turn = camera_yaw_rad - self.camera_yaw_rad
            c, s = np.cos(turn), np.sin(turn)
            delta = np.column_stack([c * delta[:, 0] - s * delta[:, 1], s * delta[:, 0] + c * delta[:, 1],
                                     delta[:, 2]])
        return np.asarray(flat + delta).reshape(p.shape)

    def to_json(self) -> dict[str, Any]:
        return {"offset_mm": list(self.offset_mm), "gradient": [list(r) for r in self.gradient],
                "origin_xy_mm": list(self.origin_xy_mm), "touches": self.touches,
                "loo_rms_mm": self.loo_rms_mm, "loo_max_mm": self.loo_max_mm,
                **({} if self.camera_yaw_rad is None else {"camera_yaw_rad": self.camera_yaw_rad})}

    @classmethod
    def from_json(cls, data: Any, source: str = "local correction") -> LocalCorrection:
        """Raises LocalCorrectionError naming the field when ``data`` is malformed."""
        if not isinstance(data, dict):
            raise LocalCorrectionError(f"{source}: expected an object")
        keys = {"offset_mm", "gradient", "origin_xy_mm", "touches", "loo_rms_mm", "loo_max_mm"}
        if not keys <= set(data) <= keys | {"camera_yaw_rad"}:
            raise LocalCorrectionError(f"{source}: expected the fields {', '.join(sorted(keys))} "
                                       "(and optionally camera_yaw_rad)")
        try:
            offset = tuple(float(_number(v)) for v in data["offset_mm"])
            gradient = tuple(tuple(float(_number(v)) for v in row) for row in data["gradient"])
            origin = tuple(float(_number(v)) for v in data["origin_xy_mm"])
            touches = data["touches"]
            if not isinstance(touches, int) or isinstance(touches, bool):
                raise TypeError("touches")
            yaw = data.get("camera_yaw_rad")
            return cls(offset, gradient, origin, touches,  # type: ignore[arg-type]
                       float(_number(data["loo_rms_mm"])), float(_number(data["loo_max_mm"])),
                       None if yaw is None else float(_number(yaw)))
        except (TypeError, ValueError) as exc:
            raise LocalCorrectionError(f"{source}: malformed ({exc})") from None


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TypeError(f"{v!r} is not a number")
    return float(v)


@dataclass(frozen=True)
class CorrectionFit:
    """The chosen ``correction`` with every touch's error before (``raw_errors_mm``, vision − probe) and its
    leave-one-out error after (``loo_errors_mm``, corrected vision − probe, the correction fitted without
    that touch), both (N, 3); ``constant_loo_rms_mm``/``affine_loo_rms_mm`` the two candidates' figures."""

    correction: LocalCorrection
    raw_errors_mm: NDArray[np.float64]
    loo_errors_mm: NDArray[np.float64]
    constant_loo_rms_mm: float
    affine_loo_rms_mm: float | None

    def as_dict(self) -> dict[str, Any]:
        return {**self.correction.to_json(), "raw_mean_mm": self.raw_errors_mm.mean(axis=0).tolist(),
                "loo_errors_mm": self.loo_errors_mm.tolist(), "constant_loo_rms_mm": self.constant_loo_rms_mm,
                "affine_loo_rms_mm": self.affine_loo_rms_mm}


def _design(xy: NDArray[np.float64], origin: NDArray[np.float64], affine: bool) -> NDArray[np.float64]:
    cols = [np.ones(len(xy))]
    if affine:
        cols += [xy[:, 0] - origin[0], xy[:, 1] - origin[1]]
    return np.column_stack(cols)


def _loo(A: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Leave-one-out residuals (N, 3) of the least-squares fit y ≈ A·c, per column of y."""
    H = A @ np.linalg.pinv(A)
    fitted = H @ y
    lev = np.clip(np.diag(H), 0.0, 1.0 - 1e-9)
    return np.asarray((y - fitted) / (1.0 - lev)[:, None])


def fit_local_correction(vision_base_mm: ArrayLike, probe_base_mm: ArrayLike, *, min_touches: int = 6,
                         affine_min_touches: int = 12, affine_gain: float = 0.15,
                         min_spread_mm: float = 150.0, camera_yaw_rad: float | None = None) -> CorrectionFit:
    """The correction that takes the vision's points onto the probe's, from N touches of crossings.

    A constant offset always; with ≥ ``affine_min_touches`` touches spread ≥ ``min_spread_mm`` in x and y,
    also an affine one, kept when its leave-one-out RMS is ``affine_gain`` (a fraction) below the
    constant's. ``camera_yaw_rad``: the yaw of the camera whose frames gave the vision's points.

    Raises:
        LocalCorrectionError: fewer than ``min_touches`` touches, mismatched arrays, or NaN.
    """
    v = np.asarray(vision_base_mm, dtype=float).reshape(-1, 3)
    p = np.asarray(probe_base_mm, dtype=float).reshape(-1, 3)
    if v.shape != p.shape:
        raise LocalCorrectionError(f"{len(v)} vision points but {len(p)} probe touches")
    if len(v) < min_touches:
        raise LocalCorrectionError(f"the local correction needs at least {min_touches} touches, got {len(v)}")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(p))):
        raise LocalCorrectionError("a vision point or a probe touch contains NaN or infinite values")
    raw = v - p
    y = -raw  # what to add to the vision point
    origin = p[:, :2].mean(axis=0)
    A0 = _design(p[:, :2], origin, affine=False)
    loo0 = _loo(A0, y)
    rms0 = float(np.sqrt(np.mean(np.sum(loo0**2, axis=1))))
    chosen_affine, rms1 = False, None
    spread = np.ptp(p[:, :2], axis=0)
    if len(v) >= affine_min_touches and np.all(spread >= min_spread_mm):
        A1 = _design(p[:, :2], origin, affine=True)
        loo1 = _loo(A1, y)
        rms1 = float(np.sqrt(np.mean(np.sum(loo1**2, axis=1))))
        chosen_affine = rms1 < (1.0 - affine_gain) * rms0
    A = _design(p[:, :2], origin, affine=chosen_affine)
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    loo = _loo(A, y)
    offset = tuple(float(c) for c in coef[0])
    gradient = tuple(tuple(float(g) for g in coef[1:, k]) for k in range(3)) if chosen_affine else ((0.0, 0.0),) * 3
    d = np.linalg.norm(loo, axis=1)  # corrected vision − probe, held out: −(y − ŷ) has the same norm
    correction = LocalCorrection(offset, gradient, (float(origin[0]), float(origin[1])), len(v),  # type: ignore[arg-type]
                                 float(np.sqrt(np.mean(d**2))), float(d.max()), camera_yaw_rad)
    return CorrectionFit(correction, raw, -loo, rms0, rms1)


__all__ = ["CorrectionFit", "LocalCorrection", "LocalCorrectionError", "fit_local_correction"]
