"""The calibration procedure's camera steps: each captures the board at a list of flange poses and fits
from the views: the intrinsics, the hand-eye (T_flange_camera) and the ToF depth correction.

The work of ``CalibrationProcedure.run_intrinsics``, ``run_hand_eye`` and ``run_depth`` (whose docstrings
say what each does and raises); the procedure keeps the state and what each redo discards. Frames: base,
flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardObservation
from calibration.depth_fit import DepthFit, board_plane_samples, fit_depth_model
from calibration.depth_model import DepthCalibrationError
from calibration.detection import BoardNotFound
from calibration.hand_eye import (
    HandEyeResult,
    calibrate_hand_eye,
    hand_eye_from_known_board,
    refine_hand_eye,
    solve_board_pose,
)
from calibration.intrinsics import IntrinsicsResult, calibrate_intrinsics
from calibration.transforms import Matrix4

if TYPE_CHECKING:
    from calibration.procedure import CalibrationProcedure


def run_intrinsics(self: CalibrationProcedure, poses: Sequence[Matrix4], min_views: int = 6) -> IntrinsicsResult:
    """``CalibrationProcedure.run_intrinsics``: capture a view at each flange pose, find the board,
    calibrate."""
    self.intrinsics = None
    self._invalidate(hand_eye=True, depth=True)
    self._views, self._observations, self._serial = [], [], None
    for i, pose in enumerate(poses):
        view = self._capture(pose)
        try:
            obs = self._detect(view)
        except BoardNotFound:
            if self.on_view:
                self.on_view(i, False, self.coverage())
            continue
        self._views.append(view)
        self._observations.append(obs)
        if self.on_view:
            self.on_view(i, True, self.coverage())
    size = (self._views[0].rgb.shape[1], self._views[0].rgb.shape[0]) if self._views else (0, 0)
    self.intrinsics = calibrate_intrinsics(self._observations, size, min_views=min_views)
    return self.intrinsics


def run_hand_eye(self: CalibrationProcedure, poses: Sequence[Matrix4]) -> HandEyeResult:
    """``CalibrationProcedure.run_hand_eye``: capture a board view at each flange pose and solve
    T_flange_camera by ``hand_eye_method``."""
    intr = self._need(self.intrinsics, "intrinsics").intrinsics
    self.hand_eye = None  # a failed redo leaves the step undone
    self._invalidate()
    flanges: list[Matrix4] = []
    observations: list[BoardObservation] = []
    depths: list[NDArray[np.uint16] | None] = []
    for pose in poses:
        view = self._capture(pose)
        try:
            observations.append(self._detect(view))
        except BoardNotFound:
            continue
        flanges.append(view.T_base_flange)
        depths.append(view.depth)
    if self.reuse_intrinsic_views and self.hand_eye_method != "known_board":
        flanges += [v.T_base_flange for v in self._views]
        observations += self._observations
        depths += [v.depth for v in self._views]
    if self.hand_eye_method == "known_board":
        fa = self._need(self.frame_alignment, "frame alignment")
        T_cb = [solve_board_pose(self._metric(o), intr, d if self.use_depth else None)
                for o, d in zip(observations, depths, strict=True)]
        self.hand_eye = hand_eye_from_known_board(fa.T_base_board, flanges, T_cb)
        return self.hand_eye
    if self.use_board_scale and self.frame_alignment is not None:
        self.board_scale, self.board_scale_hand_eye = self.board_scale_touch, None  # a redo starts afresh
    metric = [self._metric(o) for o in observations]
    T_cb = [solve_board_pose(o, intr) for o in metric]
    result = calibrate_hand_eye(flanges, T_cb)
    if self.hand_eye_method == "refined":
        if self.use_board_scale and self.frame_alignment is not None:
            # The board's scale from the arm's motions, independent of the touches' estimate: the
            # geometric mean of the two is the scale used from here on.
            free = refine_hand_eye(result, flanges, metric, intr, free_scale=True)
            self.board_scale_hand_eye = self.board_scale_touch * free.board_scale
            self.board_scale = float(np.sqrt(self.board_scale_touch * self.board_scale_hand_eye))
            metric = [self._metric(o) for o in observations]
            result = replace(result, T_flange_camera=free.T_flange_camera, T_base_board=free.T_base_board)
        result = refine_hand_eye(result, flanges, metric, intr)
    self.hand_eye = result
    return result


def run_depth(self: CalibrationProcedure, poses: Sequence[Matrix4], min_views: int = 6) -> DepthFit:
    """``CalibrationProcedure.run_depth``: capture the board at each flange pose and fit the ToF depth
    correction against the board plane."""
    intr = self._need(self.intrinsics, "intrinsics").intrinsics
    if self.use_board_scale:
        self._need(self.frame_alignment, "probe alignment")
    self.depth = None
    self._invalidate()
    samples = []
    rng = np.random.default_rng(0)
    surface = self.board_surface()
    for pose in poses:
        view = self._capture(pose)
        if view.depth is None:
            continue
        try:
            obs = self._detect(view)
        except BoardNotFound:
            continue
        T_cb = solve_board_pose(self._metric(obs), intr)
        try:
            samples.append(board_plane_samples(obs, view.depth, intr, T_cb, surface=surface, rng=rng))
        except DepthCalibrationError:
            continue
    self.depth = fit_depth_model(samples, min_views=min_views)
    return self.depth


__all__ = ["run_depth", "run_hand_eye", "run_intrinsics"]
