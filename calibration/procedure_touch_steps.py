"""The calibration procedure's touch steps: the probe frame alignment (board corners touched with the
probe, T_base_board and the board's print scale fitted) and the gun TCP (the fixed mark touched with the
gun's nose, anchored by the probe's touches). Each keeps its touches so that one can be redone alone,
and refuses a fit that keeps a flagged touch.

The work of the ``CalibrationProcedure`` methods of the same names (whose docstrings say what each does
and raises). Frames: base, flange, board; mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from calibration.frame_alignment import FrameAlignment, TouchesFlagged, align_touches
from calibration.procedure_ports import MarkTouchPorts, ProcedureError
from calibration.tool_tcp import TcpFit, TcpTouchFlagged, calibrate_tcp, tcp_touch_orientations
from calibration.touch_corners import default_touch_corners
from calibration.transforms import Matrix4, apply

if TYPE_CHECKING:
    from calibration.procedure import CalibrationProcedure


def run_frame_alignment(self: CalibrationProcedure, corners: Sequence[tuple[int, int]] | None = None,
                        T_base_board_guess: Matrix4 | None = None) -> FrameAlignment:
    """``CalibrationProcedure.run_frame_alignment``: touch the given board corners and fit
    T_base_board."""
    self.frame_alignment = None
    self._invalidate(hand_eye=self.use_board_scale or self.hand_eye_method == "known_board", depth=True)
    corners = list(corners) if corners is not None else default_touch_corners(self.board)
    board_pts = _corner_points(self, corners)
    guesses: list[NDArray[np.float64] | None] = (
        list(apply(T_base_board_guess, board_pts)) if T_base_board_guess is not None else [None] * len(corners))
    touched = np.array([self.ports.probe_touch(c, r, g) for (c, r), g in zip(corners, guesses, strict=True)])
    self.touched_corners = tuple(corners)
    self._alignment_guesses = guesses
    self._touched = touched
    return _fit_alignment(self)


def _corner_points(self: CalibrationProcedure, corners: Sequence[tuple[int, int]]) -> NDArray[np.float64]:
    """(N, 3) the named inner corners as printed, at the file's scale (board frame, mm)."""
    shape = self.board_shape()
    return np.array([shape[self.board.corner_index(c, r)] for c, r in corners])


def _fit_alignment(self: CalibrationProcedure) -> FrameAlignment:
    board_pts = _corner_points(self, self.touched_corners)
    nominal = align_touches(board_pts, self._touched, probe_sigma_mm=self.probe_sigma_mm)
    self.board_scale_hand_eye = None
    if self.use_board_scale:
        self.board_scale, self.board_scale_std = nominal.scale, nominal.scale_std
        self.board_scale_touch = nominal.scale
        metric = align_touches(board_pts * nominal.scale, self._touched, probe_sigma_mm=self.probe_sigma_mm)
        # Keep the nominal fit's scale diagnostic (the metric fit's scale is 1 by construction).
        fit = replace(metric, scale=nominal.scale, scale_std=nominal.scale_std,
                      scale_suspect=nominal.scale_suspect, message=nominal.message)
    else:
        self.board_scale, self.board_scale_std = 1.0, nominal.scale_std
        fit = nominal
    self.frame_alignment = fit
    return fit


def redo_touch(self: CalibrationProcedure, index: int) -> FrameAlignment:
    """``CalibrationProcedure.redo_touch``: touch alignment corner ``index`` again and refit."""
    self._need(self.frame_alignment, "probe alignment")
    if not 0 <= index < len(self.touched_corners):
        raise ProcedureError(f"there is no touch {index + 1}: the alignment has {len(self.touched_corners)}")
    self._invalidate(hand_eye=self.use_board_scale or self.hand_eye_method == "known_board", depth=True)
    c, r = self.touched_corners[index]
    touched = self._touched.copy()
    touched[index] = self.ports.probe_touch(c, r, self._alignment_guesses[index])
    self._touched = touched
    return _fit_alignment(self)


def check_touches(self: CalibrationProcedure) -> None:
    """``CalibrationProcedure.check_touches``: refuse a probe alignment that keeps a flagged touch."""
    fa = self._need(self.frame_alignment, "probe alignment")
    if fa.flags.any:
        raise TouchesFlagged("probe alignment: " + fa.flags.describe(fa.loo_residuals_mm) + "; redo "
                             + ("that touch" if len(fa.flags.flagged) == 1 else "those touches"), fa.flags.flagged)


def run_gun_tcp(self: CalibrationProcedure, ports: MarkTouchPorts,
                orientations: Sequence[NDArray[np.float64]] | None = None,
                anchor_orientations: Sequence[NDArray[np.float64]] | None = None) -> TcpFit:
    """``CalibrationProcedure.run_gun_tcp``: touch the fixed mark with the gun's nose (and the probe's,
    as anchors) and fit the gun's TCP."""
    self.gun_tcp = None
    R_list = list(orientations) if orientations is not None else tcp_touch_orientations(35.0, 12)
    anchors = (list(anchor_orientations) if anchor_orientations is not None
               else tcp_touch_orientations(0.0, 0, roll_steps_deg=(0.0, 120.0, -120.0)))
    plan = [("gun", R) for R in R_list] + [("probe", R) for R in anchors]
    touches = [(tool, R, ports.mark_touch(tool, R, i, len(plan))) for i, (tool, R) in enumerate(plan, start=1)]
    self._mark_touches = touches
    self._mark_ports = ports
    return _fit_gun_tcp(self)


def _fit_gun_tcp(self: CalibrationProcedure) -> TcpFit:
    gun = [F for tool, _, F in self._mark_touches if tool == "gun"]
    anchors = [apply(F @ self.T_flange_probe, np.zeros(3)) for tool, _, F in self._mark_touches if tool == "probe"]
    self.gun_tcp = calibrate_tcp(gun, anchor_points_base_mm=np.array(anchors) if anchors else None,
                                 touch_sigma_mm=self.probe_sigma_mm, anchor_sigma_mm=self.probe_sigma_mm)
    return self.gun_tcp


def redo_gun_touch(self: CalibrationProcedure, index: int) -> TcpFit:
    """``CalibrationProcedure.redo_gun_touch``: touch the mark again for gun touch ``index`` and refit."""
    if not self._mark_touches:
        raise ProcedureError("run the gun TCP step first")
    gun_idx = [i for i, (tool, _, _) in enumerate(self._mark_touches) if tool == "gun"]
    if not 0 <= index < len(gun_idx):
        raise ProcedureError(f"there is no gun touch {index + 1}: the step has {len(gun_idx)}")
    k = gun_idx[index]
    tool, R, _ = self._mark_touches[k]
    assert self._mark_ports is not None
    self._mark_touches[k] = (tool, R, self._mark_ports.mark_touch(tool, R, index + 1, len(self._mark_touches)))
    return _fit_gun_tcp(self)


def check_gun_touches(self: CalibrationProcedure) -> None:
    """``CalibrationProcedure.check_gun_touches``: refuse a gun TCP fit that keeps a flagged touch."""
    fit = self._need(self.gun_tcp, "gun TCP")
    if fit.flags.any:
        raise TcpTouchFlagged("gun TCP: " + fit.flags.describe(fit.loo_residuals_mm) + "; redo "
                              + ("that touch" if len(fit.flags.flagged) == 1 else "those touches"),
                              fit.flags.flagged)


__all__ = ["check_gun_touches", "check_touches", "redo_gun_touch", "redo_touch", "run_frame_alignment",
           "run_gun_tcp"]
