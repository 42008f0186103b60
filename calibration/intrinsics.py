"""Camera intrinsics by Zhang's method over several board views, releasing the board's shape.

A printed board is not its file: it is bowed by a fraction of a millimetre and each corner sits a few
hundredths off the grid. Zhang's method assumes the file's flat grid, and a 0.4 mm bow is enough to
move the focal length by 0.3 % (which then scales every PnP distance). So by default the board's corner
positions are refined with the intrinsics (``cv2.calibrateCameraROExtended``, the "release object"
method of Strobl & Hirzinger, "More accurate pinhole camera calibration with imperfect planar target",
ICCV workshops 2011): three corners stay fixed (the first, the last, and the end of the first row), which
keep the file's scale along that row; the rest move in 3D. The refined shape is returned
(``object_points``) for the later steps. ``release_object=False`` is the plain method
(``cv2.calibrateCameraExtended``).

What the paper reports, and more: the coefficients with their standard deviations (its Table 1), the
mean reprojection error per axis (Table 2), the error of every image, and each image's rotation and
translation uncertainty (Fig. 13). Views whose error stands out are rejected one at a time (worst first,
against a median + k·MAD threshold) and named in the result. A low RMS alone does not prove a good
calibration: a 0.5 % focal error doubles the hand-eye error while the RMS looks fine, which is why the
focal standard deviations and the coverage are reported too.

Units: pixels for image quantities, mm for board and translation quantities, degrees for rotations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardObservation
from vision.capture import CameraIntrinsics

DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3")


class IntrinsicsError(ValueError):
    """The views cannot give a trustworthy calibration (too few, inconsistent, or degenerate)."""


@dataclass(frozen=True)
class ViewReport:
    """One view's share of the calibration.

    ``rms_px`` is its reprojection RMS; ``rotation_std_deg``/``translation_std_mm`` are the standard
    deviations of its board pose (rx, ry, rz rotation-vector components; tx, ty, tz camera frame).
    """

    index: int
    rms_px: float
    rotation_std_deg: tuple[float, float, float]
    translation_std_mm: tuple[float, float, float]


@dataclass(frozen=True)
class RejectedView:
    """A view dropped as an outlier: its index in the input and its error when it was dropped (px)."""

    index: int
    rms_px: float
    threshold_px: float


@dataclass(frozen=True)
class IntrinsicsResult:
    """Result of an intrinsic calibration.

    ``coefficients`` maps fx, fy, cx, cy, k1, k2, p1, p2, k3 to (value, standard deviation).
    ``mean_abs_error_px`` is the mean |reprojection error| along (x, y) over all corners used; ``rms_px``
    the overall RMS. ``views`` covers the views kept, ``rejected`` the views dropped as outliers, in the
    order they were dropped. ``T_camera_board`` holds each kept view's board pose (4x4, mm).
    ``object_points`` (N, 3): the board's corners as the fit found them (board frame, mm, in the order of
    the views' points), or None when the shape was not released; ``object_std_mm`` their 1σ (N, 3).
    """

    intrinsics: CameraIntrinsics
    rms_px: float
    mean_abs_error_px: tuple[float, float]
    coefficients: dict[str, tuple[float, float]]
    views: tuple[ViewReport, ...]
    rejected: tuple[RejectedView, ...]
    T_camera_board: tuple[NDArray[np.float64], ...]
    object_points: NDArray[np.float64] | None = None
    object_std_mm: NDArray[np.float64] | None = None

    @property
    def used_indices(self) -> tuple[int, ...]:
        return tuple(v.index for v in self.views)

    def table(self) -> str:
        """The coefficients as a plain-text table (value ± σ), like the paper's Table 1."""
        lines = [f"{'param':>6} {'value':>14} {'std':>12}"]
        for name, (value, std) in self.coefficients.items():
            lines.append(f"{name:>6} {value:>14.6f} {std:>12.6f}")
        lines.append(f"rms {self.rms_px:.4f} px; mean |err| x {self.mean_abs_error_px[0]:.4f}, "
                     f"y {self.mean_abs_error_px[1]:.4f} px")
        if self.rejected:
            lines.append("rejected views: " + ", ".join(f"#{r.index} ({r.rms_px:.3f} px)" for r in self.rejected))
        return "\n".join(lines)


@dataclass(frozen=True)
class _Fit:
    rms: float
    K: NDArray[np.float64]
    dist: NDArray[np.float64]
    rvecs: list[NDArray[np.float64]]
    tvecs: list[NDArray[np.float64]]
    std_intr: NDArray[np.float64]
    std_extr: NDArray[np.float64]
    per_view: NDArray[np.float64]
    object_points: NDArray[np.float64] | None = None
    object_std: NDArray[np.float64] | None = None


def _f64(a: object) -> NDArray[np.float64]:
    return np.asarray(a, dtype=np.float64)


def _fixed_point(obs: Sequence[BoardObservation]) -> int | None:
    """The index of the third fixed corner (the end of the first row) when every view holds the same
    full, ordered grid of corners (the release-object method needs that), else None."""
    first = obs[0].object_points
    if not all(o.object_points.shape == first.shape and np.allclose(o.object_points, first) for o in obs):
        return None
    row = np.flatnonzero(np.isclose(first[:, 1], first[0, 1]))
    return int(row[-1]) if len(row) >= 3 and row[-1] < len(first) - 1 else None


def _fit(obs: Sequence[BoardObservation], size: tuple[int, int], flags: int, release_object: bool) -> _Fit:
    obj = [o.object_points.astype(np.float32) for o in obs]
    img = [o.image_points.astype(np.float32).reshape(-1, 1, 2) for o in obs]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    fixed = _fixed_point(obs) if release_object else None
    try:
        if fixed is None:
            rms, K, dist, rvecs, tvecs, std_i, std_e, per_view = cv2.calibrateCameraExtended(
                obj, img, size, np.eye(3), np.zeros(5), flags=flags, criteria=criteria)
            new_obj = std_o = None
        else:
            rms, K, dist, rvecs, tvecs, new_obj, std_i, std_e, std_o, per_view = cv2.calibrateCameraROExtended(
                obj, img, size, fixed, np.eye(3), np.zeros(5), flags=flags, criteria=criteria)
    except cv2.error as exc:
        raise IntrinsicsError(f"calibrateCamera failed: {exc.err}") from None
    return _Fit(float(rms), _f64(K), _f64(dist).ravel(), [_f64(r) for r in rvecs], [_f64(t) for t in tvecs],
                _f64(std_i).ravel(), _f64(std_e).ravel(), _f64(per_view).ravel(),
                None if new_obj is None else _f64(new_obj).reshape(-1, 3),
                None if std_o is None else _f64(std_o).reshape(-1, 3))


def calibrate_intrinsics(
    observations: Sequence[BoardObservation],
    image_size: tuple[int, int],
    *,
    min_views: int = 6,
    reject_outliers: bool = True,
    mad_k: float = 4.0,
    min_threshold_px: float = 0.15,
    flags: int = 0,
    release_object: bool = True,
) -> IntrinsicsResult:
    """Calibrate from board views; ``image_size`` is (width, height) px. With ``release_object`` (and
    every view a full board in the same corner order) the board's shape is refined too (module docstring).

    Outlier rejection: after each fit, a view whose RMS exceeds
    max(median + ``mad_k`` · 1.4826 · MAD, ``min_threshold_px``) is dropped — the worst one only — and
    the fit is repeated, as long as at least ``min_views`` remain.

    Raises:
        IntrinsicsError: fewer than ``min_views`` views, or the fit failed.
    """
    obs = list(observations)
    if len(obs) < min_views:
        raise IntrinsicsError(f"intrinsic calibration needs at least {min_views} board views, got {len(obs)}")
    width, height = image_size
    indices = list(range(len(obs)))
    rejected: list[RejectedView] = []
    fit = _fit(obs, (width, height), flags, release_object)
    while reject_outliers and len(indices) > min_views:
        errs = fit.per_view
        med = float(np.median(errs))
        mad = float(np.median(np.abs(errs - med))) * 1.4826
        threshold = max(med + mad_k * mad, min_threshold_px)
        worst = int(np.argmax(errs))
        if errs[worst] <= threshold:
            break
        rejected.append(RejectedView(indices[worst], float(errs[worst]), threshold))
        del indices[worst]
        fit = _fit([obs[i] for i in indices], (width, height), flags, release_object)

    used = [obs[i] for i in indices]
    K, dist = fit.K, fit.dist
    residuals = []
    for o, rvec, tvec in zip(used, fit.rvecs, fit.tvecs, strict=True):
        points = o.object_points if fit.object_points is None else fit.object_points
        px, _ = cv2.projectPoints(points, rvec, tvec, K, dist)
        residuals.append(px.reshape(-1, 2) - o.image_points)
    res = np.concatenate(residuals)
    std = fit.std_intr
    values = [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist[:5]]
    names = ("fx", "fy", "cx", "cy", *DISTORTION_NAMES)
    coefficients = {n: (float(v), float(s)) for n, v, s in zip(names, values, std[: len(names)], strict=True)}

    views = []
    T_camera_board = []
    for k, (i, rvec, tvec) in enumerate(zip(indices, fit.rvecs, fit.tvecs, strict=True)):
        e = fit.std_extr[6 * k : 6 * k + 6]
        views.append(ViewReport(
            index=i,
            rms_px=float(fit.per_view[k]),
            rotation_std_deg=tuple(float(np.degrees(x)) for x in e[:3]),  # type: ignore[arg-type]
            translation_std_mm=tuple(float(x) for x in e[3:]),  # type: ignore[arg-type]
        ))
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = np.asarray(tvec).ravel()
        T_camera_board.append(T)

    intr = CameraIntrinsics(
        width=width, height=height, fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]),
        cy=float(K[1, 2]), distortion=tuple(float(d) for d in dist[:5]),
    )
    return IntrinsicsResult(
        intrinsics=intr,
        rms_px=float(np.sqrt((res**2).sum(axis=1).mean())),
        mean_abs_error_px=(float(np.abs(res[:, 0]).mean()), float(np.abs(res[:, 1]).mean())),
        coefficients=coefficients,
        views=tuple(views),
        rejected=tuple(rejected),
        T_camera_board=tuple(T_camera_board),
        object_points=fit.object_points,
        object_std_mm=fit.object_std,
    )
