"""Scoring a calibration against the simulator's truth: what the wizard's estimates missed by.

The calibration procedure reports only what it measured itself; this module, which only the
simulator's evaluation uses, adds the ``*_error_*`` figures that need the true intrinsics, hand-eye and
board pose. Frames: base, flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.procedure import CalibrationProcedure
from calibration.transforms import apply, rotation_angle_deg
from vision.capture import CameraIntrinsics


@dataclass(frozen=True)
class CalibrationTruth:
    """What a simulator knows. Any field may be None (then its errors are not reported)."""

    intrinsics: CameraIntrinsics | None = None
    T_flange_camera: NDArray[np.float64] | None = None
    T_base_board: NDArray[np.float64] | None = None


def score_procedure(procedure: CalibrationProcedure, truth: CalibrationTruth) -> dict[str, Any]:
    """The error figures, keyed like ``CalibrationProcedure.metrics`` so the two merge section by section."""
    out: dict[str, Any] = {}
    if procedure.intrinsics is not None and truth.intrinsics is not None:
        found, true = procedure.intrinsics.intrinsics, truth.intrinsics
        out["intrinsics"] = {"fx_error_pct": 100 * (found.fx - true.fx) / true.fx,
                             "fy_error_pct": 100 * (found.fy - true.fy) / true.fy}
    if procedure.frame_alignment is not None and truth.T_base_board is not None:
        pts = procedure.board.corner_points()
        e = np.linalg.norm(apply(procedure.frame_alignment.T_base_board, pts) - apply(truth.T_base_board, pts), axis=1)
        out["frame_alignment"] = {"error_mm": float(e.mean()), "error_max_mm": float(e.max())}
    if procedure.hand_eye is not None and truth.T_flange_camera is not None:
        X, Xt = procedure.hand_eye.T_flange_camera, truth.T_flange_camera
        out["hand_eye"] = {"translation_error_mm": float(np.linalg.norm(X[:3, 3] - Xt[:3, 3])),
                           "rotation_error_deg": rotation_angle_deg(X[:3, :3], Xt[:3, :3])}
    return out


def merge_metrics(measured: dict[str, Any], scored: dict[str, Any]) -> dict[str, Any]:
    """``measured`` with each section of ``scored`` added into it (a new dict; neither is changed)."""
    out = dict(measured)
    for section, figures in scored.items():
        out[section] = {**out.get(section, {}), **figures} if isinstance(figures, dict) else figures
    return out
