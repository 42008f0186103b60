"""The calibration procedure's validation step: the displacement test (the board measured from a view
pose and from poses shifted by known displacements) and the probe check (the vision's corners, and the
depth path's, against the probe's touches at hold-out corners).

The work of ``CalibrationProcedure.run_validation`` (whose docstring says what it does and raises).
Frames: base, flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardObservation
from calibration.depth_points import points_from_depth
from calibration.hand_eye import solve_board_pose
from calibration.procedure_ports import CalibrationView
from calibration.touch_corners import holdout_corners
from calibration.transforms import Matrix4, apply
from calibration.validation import DisplacementReport, ProbeCheck, displacement_test, probe_check

if TYPE_CHECKING:
    from calibration.procedure import CalibrationProcedure


def run_validation(
    self: CalibrationProcedure,
    T_base_flange_view: Matrix4,
    displacements_mm: Sequence[Sequence[float]] = ((50.0, 0.0, 0.0), (0.0, 60.0, 0.0), (0.0, 0.0, 50.0)),
    holdouts: Sequence[tuple[int, int]] | None = None,
) -> tuple[DisplacementReport, ProbeCheck]:
    """``CalibrationProcedure.run_validation``: the displacement test at ``T_base_flange_view`` and the
    probe check at ≥ 9 hold-out corners."""
    self._need(self.hand_eye, "hand-eye")
    intr = self._need(self.intrinsics, "intrinsics").intrinsics
    self._invalidate()
    X = self.hand_eye.T_flange_camera  # type: ignore[union-attr]
    base_view = self._capture(T_base_flange_view)
    base_obs = self._detect(base_view)
    T_base_cam0 = base_view.T_base_flange @ X
    centre = self.board.corner_index(self.board.cols // 2, self.board.rows // 2)
    obj = self.metric_corner_points()[centre]
    p0 = apply(T_base_cam0 @ solve_board_pose(self._metric(base_obs), intr), obj)
    originals, moved, commanded = [], [], []
    for d in displacements_mm:
        shifted = np.array(T_base_flange_view, dtype=float)
        shifted[:3, 3] += np.asarray(d, float)
        view = self._capture(shifted)
        T_cb = solve_board_pose(self._metric(self._detect(view)), intr)
        originals.append(p0)
        moved.append(apply(T_base_cam0 @ T_cb, obj))
        commanded.append(-(view.T_base_flange[:3, 3] - base_view.T_base_flange[:3, 3]))
    self.displacement = displacement_test(np.array(originals), np.array(moved), np.array(commanded))

    holdouts = list(holdouts) if holdouts is not None else holdout_corners(self.board, self.touched_corners)
    vision_all = self._board_corners_base(base_view, base_obs)
    idx = [self.board.corner_index(c, r) for c, r in holdouts]
    vision = vision_all[idx]
    depth_path = _corners_through_depth(self, base_view, base_obs, idx)
    probe = np.array([self.ports.probe_touch(c, r, v) for (c, r), v in zip(holdouts, vision, strict=True)])
    self.ports.move_flange(np.asarray(T_base_flange_view, float))  # back to the view pose, clear of the board
    self.probe = probe_check(vision, probe, tolerance_mm=self.tolerance_mm)
    if depth_path is not None and np.all(np.isfinite(depth_path)):
        self.probe_depth = probe_check(depth_path, probe, tolerance_mm=self.limits.board_depth_probe_max_mm)
    return self.displacement, self.probe


def _corners_through_depth(self: CalibrationProcedure, view: CalibrationView, obs: BoardObservation,
                           idx: Sequence[int]) -> NDArray[np.float64] | None:
    """(N, 3) the corners ``idx`` in base through the depth path, as the cell's vision would place
    them: the corner's pixel, the depth around it corrected as the camera driver corrects it (the
    depth model, rounded to uint16 mm), the ray through the pixel; None without a depth image."""
    if view.depth is None:
        return None
    intr = self._need(self.intrinsics, "intrinsics").intrinsics
    X = self._need(self.hand_eye, "hand-eye").T_flange_camera
    depth = view.depth
    if self.depth is not None:
        depth = self.depth.model.correct_image(depth, self.depth.model.pixel_maps(intr))
    cam = points_from_depth(obs.image_points[list(idx)], depth, intr)
    return apply(view.T_base_flange @ X, cam)


__all__ = ["run_validation"]
