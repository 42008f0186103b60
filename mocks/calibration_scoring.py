"""Scoring a calibration against the simulator's truth: what the wizard's estimates missed by.

The calibration procedure reports only what it measured itself; this module, which only the
simulator's evaluation uses, adds the ``*_error_*`` figures that need the true intrinsics, hand-eye,
board, gun TCP and ToF errors.

The depth figures are what is left after the calibration's depth correction, measured the way the cell
meets depth: flat targets facing the camera at 500-900 mm (the working range about the 700 mm station
height), each rendered perfect, passed through the world's ToF errors (``mocks.sensor_errors``: range
offset, scale, wiggling, registration) and then through the calibration's correction as the camera
driver applies it (uint16). ``offset_error_mm`` is the residual at 700 mm and ``scale_error_pct`` its
slope over the range (a straight line fitted to the mean residual of the image's central half at each
distance); ``max_error_mm`` the worst mean residual of any of a 3x3 grid of image patches at any distance.

Frames: base, flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.depth_model import DepthModel
from calibration.procedure import CalibrationProcedure
from calibration.transforms import apply, rotation_angle_deg
from mocks.sensor_errors import ToFDepthModel
from mocks.sim_errors import SimErrors
from vision.capture import CameraIntrinsics

DEPTH_SCORE_RANGE_MM = (500.0, 900.0)
DEPTH_SCORE_REFERENCE_MM = 700.0


@dataclass(frozen=True)
class CalibrationTruth:
    """What a simulator knows. Any field may be None (then its errors are not reported).

    ``board_corners_base_mm``: the board's TRUE printed inner corners in base (N, 3) (with a print
    error they are not ``T_base_board`` applied to the file's corners); ``depth_errors``: the world whose
    ToF errors the depth correction is scored against.
    """

    intrinsics: CameraIntrinsics | None = None
    T_flange_camera: NDArray[np.float64] | None = None
    T_base_board: NDArray[np.float64] | None = None
    T_flange_gun: NDArray[np.float64] | None = None
    depth_errors: SimErrors | None = None
    board_corners_base_mm: NDArray[np.float64] | None = None


def depth_residual(model: DepthModel | None, errors: SimErrors, intrinsics: CameraIntrinsics,
                   distances_mm: NDArray[np.float64] | None = None) -> dict[str, float]:
    """The depth error left after ``model`` (None: no correction) in the world ``errors`` (see the module
    docstring): ``offset_error_mm``, ``scale_error_pct``, ``max_error_mm``."""
    z_all = np.arange(*DEPTH_SCORE_RANGE_MM, 25.0) if distances_mm is None else np.asarray(distances_mm, float)
    if z_all[-1] < DEPTH_SCORE_RANGE_MM[1]:
        z_all = np.append(z_all, DEPTH_SCORE_RANGE_MM[1])
    tof = ToFDepthModel(errors)
    h, w = intrinsics.height, intrinsics.width
    maps = None if model is None else model.pixel_maps(intrinsics)
    centre = (slice(h // 4, 3 * h // 4), slice(w // 4, 3 * w // 4))
    patches = [(slice(i * h // 3, (i + 1) * h // 3), slice(j * w // 3, (j + 1) * w // 3))
               for i in range(3) for j in range(3)]
    means, worst = [], 0.0
    for z in z_all:
        perfect = np.full((h, w), round(float(z)), np.uint16)
        measured = tof.apply(perfect, intrinsics)
        corrected = measured if model is None or maps is None else model.correct_image(measured, maps)
        err = np.where(corrected > 0, corrected.astype(float) - float(round(z)), np.nan)
        means.append(float(np.nanmean(err[centre])))
        worst = max(worst, max(abs(float(np.nanmean(err[p]))) for p in patches))
    slope, at_ref = np.polyfit(z_all - DEPTH_SCORE_REFERENCE_MM, np.array(means), 1)
    return {"offset_error_mm": float(at_ref), "scale_error_pct": float(100.0 * slope), "max_error_mm": float(worst)}


def score_procedure(procedure: CalibrationProcedure, truth: CalibrationTruth) -> dict[str, Any]:
    """The error figures, keyed like ``CalibrationProcedure.metrics`` so the two merge section by section."""
    out: dict[str, Any] = {}
    if procedure.intrinsics is not None and truth.intrinsics is not None:
        found, true = procedure.intrinsics.intrinsics, truth.intrinsics
        out["intrinsics"] = {"fx_error_pct": 100 * (found.fx - true.fx) / true.fx,
                             "fy_error_pct": 100 * (found.fy - true.fy) / true.fy}
    if procedure.frame_alignment is not None and (truth.T_base_board is not None
                                                  or truth.board_corners_base_mm is not None):
        fitted = apply(procedure.frame_alignment.T_base_board, procedure.metric_corner_points())
        true_pts = (truth.board_corners_base_mm if truth.board_corners_base_mm is not None
                    else apply(np.asarray(truth.T_base_board), procedure.board.corner_points()))
        e = np.linalg.norm(fitted - true_pts, axis=1)
        out["frame_alignment"] = {"error_mm": float(e.mean()), "error_max_mm": float(e.max())}
        if truth.depth_errors is not None:
            out["frame_alignment"]["board_scale_error_pct"] = 100 * (
                procedure.board_scale - (1 + truth.depth_errors.board_scale))
    if procedure.hand_eye is not None and truth.T_flange_camera is not None:
        X, Xt = procedure.hand_eye.T_flange_camera, truth.T_flange_camera
        out["hand_eye"] = {"translation_error_mm": float(np.linalg.norm(X[:3, 3] - Xt[:3, 3])),
                           "rotation_error_deg": rotation_angle_deg(X[:3, :3], Xt[:3, :3])}
    if truth.depth_errors is not None and truth.intrinsics is not None:
        model = procedure.depth.model if procedure.depth is not None else None
        out["depth"] = depth_residual(model, truth.depth_errors, truth.intrinsics)
        if model is None:
            out["depth"]["calibrated"] = False
    if truth.T_flange_gun is not None:
        t = procedure.T_flange_gun_measured[:3, 3]
        out["gun_tcp"] = {"error_mm": float(np.linalg.norm(t - truth.T_flange_gun[:3, 3])),
                          "error_xyz_mm": (t - truth.T_flange_gun[:3, 3]).tolist(),
                          "measured": procedure.gun_tcp is not None}
    return out


def merge_metrics(measured: dict[str, Any], scored: dict[str, Any]) -> dict[str, Any]:
    """``measured`` with each section of ``scored`` added into it (a new dict; neither is changed)."""
    out = dict(measured)
    for section, figures in scored.items():
        out[section] = {**out.get(section, {}), **figures} if isinstance(figures, dict) else figures
    return out
