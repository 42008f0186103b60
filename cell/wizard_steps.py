"""The calibration wizard's steps (``cell.wizard`` describes them): what each one plans, asks the
procedure and shows, on the cell's device ports; and the live figures per view and per touch.

``CalibrationWizard`` (``cell.wizard``) builds on ``WizardSteps`` with the operator's choices between the
steps (go on, redo, redo one touch, abort, save). Frames: base, flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardSpec
from calibration.calibration_file import CellCalibration
from calibration.coverage import Coverage
from calibration.detection import ChessboardDetector
from calibration.frame_alignment import FrameAlignment, FrameAlignmentError, align_touches
from calibration.gates import GateLimits
from calibration.hand_eye import solve_board_pose
from calibration.procedure import (
    CalibrationProcedure,
    ProcedureError,
    default_touch_corners,
    holdout_corners,
)
from calibration.tool_tcp import tcp_touch_orientations
from calibration.transforms import Matrix4
from calibration.view_planning import (
    ViewSpec,
    depth_views,
    hand_eye_views,
    intrinsics_views,
    plan_flange_poses,
)
from cell.wizard_ports import ArmCameraPorts, TouchRequest
from cell.wizard_report import (
    alignment_text,
    coverage_text,
    depth_text,
    displacement_table,
    gun_tcp_text,
    hand_eye_text,
    intrinsics_text,
    probe_text,
    touch_text,
)
from cell.wizard_ui import ConsoleUI
from cell.wizard_validate import MatValidation
from vision.capture import CameraIntrinsics

STEPS = ("intrinsics", "probe alignment", "hand-eye", "depth", "gun TCP", "board validation", "mat validation")
MatValidate = Callable[[CellCalibration], MatValidation]
"""Runs the mat validation for a calibration (the board taken away, the arm over the mat)."""


@dataclass(frozen=True)
class WizardSettings:
    """How the wizard plans: the farthest view distance (mm), the arm's reach check on flange poses,
    the validation view distance (mm), the number of alignment touches (a 5x5 grid by default), the
    depth views' nearest and farthest distance (mm), the gun TCP's touches (tilt in degrees, number of
    tilt directions), whether the probe also touches the mark (anchoring the gun's fit), the gates'
    limits, and the mat validation's pass limit (mm)."""

    max_distance_mm: float = 950.0
    validation_distance_mm: float = 700.0
    touch_grid: tuple[int, int] = (5, 5)
    reachable: Callable[[Matrix4], bool] | None = None
    depth_range_mm: tuple[float, float] = (520.0, 1060.0)
    gun_tilt_deg: float = 35.0
    gun_directions: int = 12
    probe_anchors: int = 3
    limits: GateLimits = field(default_factory=GateLimits)


class WizardSteps:
    """The wizard's state and its steps, one at a time (``run_step``). The arguments are
    ``CalibrationWizard``'s."""

    def __init__(self, ports: ArmCameraPorts, ui: ConsoleUI, initial: CellCalibration, out_path: Path, *,
                 board: BoardSpec | None = None, settings: WizardSettings | None = None,
                 evaluate: Callable[[CalibrationProcedure, dict[str, Any]], dict[str, Any]] | None = None,
                 validate_on_mat: MatValidate | None = None) -> None:
        self.ports = ports
        self.ui = ui
        self.initial = initial
        self.out_path = Path(out_path)
        self.board = board or BoardSpec()
        self.settings = settings or WizardSettings()
        self.evaluate = evaluate
        self.validate_on_mat = validate_on_mat
        self.procedure = CalibrationProcedure(ports, self.board, initial.T_flange_probe, initial.T_flange_gun,
                                              on_view=self._on_view, limits=self.settings.limits)
        self.board_guess: Matrix4 | None = None
        self.mat: MatValidation | None = None
        self._mat_for: tuple[object, ...] = ()
        self._planned = 0
        self._touch_board: list[NDArray[np.float64]] = []
        self._touch_base: list[NDArray[np.float64]] = []
        self._touch_mode = "align"
        ports.on_touch = self._on_touch

    # -- best current knowledge ----------------------------------------------------------------------
    def _K(self) -> CameraIntrinsics:
        p = self.procedure
        return p.intrinsics.intrinsics if p.intrinsics is not None else self.initial.intrinsics

    def _X(self) -> Matrix4:
        p = self.procedure
        return p.hand_eye.T_flange_camera if p.hand_eye is not None else self.initial.T_flange_camera

    def _B(self) -> Matrix4:
        p = self.procedure
        if p.frame_alignment is not None:
            return p.frame_alignment.T_base_board
        if self.board_guess is None:
            raise ProcedureError("locate the board first")
        return self.board_guess

    def _plan(self, views: Sequence[ViewSpec], *, max_distance_mm: float | None = None,
              keep_distance: bool = False) -> list[Matrix4]:
        poses = plan_flange_poses(self.board, self._B(), self._X(), self._K(), views,
                                  max_distance_mm=max_distance_mm or self.settings.max_distance_mm,
                                  reachable=self.settings.reachable, keep_distance=keep_distance)
        if not poses:
            raise ProcedureError("no planned view both shows the whole board and is reachable; move the board "
                                 "closer to the arm")
        return poses

    # -- steps ---------------------------------------------------------------------------------------
    def locate_board(self) -> Matrix4:
        """The board's rough pose from one frame where the arm is now (the operator put it in view).

        Raises:
            BoardNotFound: the board is not (wholly) in view.
        """
        view = self.ports.capture_here()
        obs = ChessboardDetector(self.board).detect(view.rgb)
        T_cb = solve_board_pose(obs, self.initial.intrinsics)
        self.board_guess = view.T_base_flange @ self.initial.T_flange_camera @ T_cb
        self.ports.hub = view.T_base_flange  # big reorientations go through here
        where = ", ".join(f"{v:.0f}" for v in self.board_guess[:3, 3])
        self.ui.say(f"Board found: its origin corner is at about ({where}) mm in base (from the starting "
                    "calibration; the steps below measure it properly).")
        return self.board_guess

    def _on_view(self, index: int, found: bool, coverage: Coverage | None) -> None:
        state = "board found" if found else "board NOT found (view skipped)"
        self.ui.say(f"view {index + 1}/{self._planned}: {state}")
        if coverage is not None and (not found or index + 1 == self._planned or index % 5 == 4):
            self.ui.say(coverage_text(coverage))

    def _on_touch(self, request: TouchRequest, point: NDArray[np.float64]) -> None:
        """Live figures per touch: the running alignment's leave-one-out residuals, or, for hold-out
        touches, the vision chain's miss at that point; for a touch of the mark, where the flange was."""
        if request.mark:
            self.ui.say(f"{request.tool} touch {request.index}/{request.total}: flange at "
                        + ", ".join(f"{v:.1f}" for v in point) + " mm")
            return
        if self._touch_mode == "holdout" or request.board_corner is None:
            miss = "" if request.guess_base_mm is None else (
                f"; vision − probe {np.linalg.norm(request.guess_base_mm - point):.2f} mm")
            self.ui.say(f"hold-out touch {request.index}/{request.total} {request.label}: probe at "
                        + ", ".join(f"{v:.1f}" for v in point) + f" mm{miss}")
            return
        col, row = request.board_corner
        self._touch_board.append(self.board.corner_points()[self.board.corner_index(col, row)])
        self._touch_base.append(point)
        fit: FrameAlignment | None = None
        board_pts = np.array(self._touch_board)
        if _leave_one_out_spread(board_pts):
            try:
                fit = align_touches(board_pts, np.array(self._touch_base), min_points=4)
            except FrameAlignmentError:
                fit = None
        self.ui.say(touch_text(request.index, request.total, f"corner ({col}, {row})", point, fit))

    def run_step(self, step: int) -> None:
        """Run (or redo) one step and show its figures.

        Raises:
            TouchesFlagged, TcpTouchFlagged: a touch of the step is beyond its limit (the fit is kept).
            And what the step's maths raises (``STEP_ERRORS``).
        """
        p = self.procedure
        self.ui.say(f"\n== Step {step + 1}/{len(STEPS)}: {STEPS[step]} ==", style="bold cyan")
        s = self.settings
        if step == 0:
            poses = self._plan(intrinsics_views(self._K()))
            self._planned = len(poses)
            self.ui.say(f"Capturing {len(poses)} views that sweep the board over the whole image.")
            self.ui.say(intrinsics_text(p.run_intrinsics(poses)))
        elif step == 1:
            corners = default_touch_corners(self.board, *s.touch_grid)
            self.ui.say(f"Probe alignment: {len(corners)} touches. The arm goes into freedrive for each; "
                        "bring the probe tip to the named corner and press Enter.")
            self._touch_board, self._touch_base, self._touch_mode = [], [], "align"
            self.ports.start_series(len(corners))
            self.ui.say(alignment_text(p.run_frame_alignment(corners, T_base_board_guess=self._B())))
            p.check_touches()
        elif step == 2:
            before = self._X()
            poses = self._plan(hand_eye_views())
            self.ui.say(f"Capturing {len(poses)} hand-eye views (plus the intrinsic views).")
            self.ui.say(hand_eye_text(p.run_hand_eye(poses), before))
        elif step == 3:
            near, far = s.depth_range_mm
            poses = self._plan(depth_views(self._K(), near, far), keep_distance=True)
            self.ui.say(f"Depth: capturing {len(poses)} views of the board from {near:.0f} to {far:.0f} mm.")
            self.ui.say(depth_text(p.run_depth(poses)))
        elif step == 4:
            orientations = tcp_touch_orientations(s.gun_tilt_deg, s.gun_directions)
            anchors = tcp_touch_orientations(0.0, 0, roll_steps_deg=(0.0, 120.0, -120.0))[:s.probe_anchors]
            self.ui.say(f"Gun TCP: {len(orientations)} touches of the touch-off mark with the gun's nose"
                        + (f", then {len(anchors)} with the probe" if anchors else "")
                        + ". Freedrive is on for each; hold the tool as named, its tip on the mark, and press Enter.")
            fit = p.run_gun_tcp(self.ports, orientations, anchors)
            self.ui.say(gun_tcp_text(fit, self.initial.T_flange_gun))
            p.check_gun_touches()
        elif step == 5:
            view = self._plan([ViewSpec(s.validation_distance_mm)])[0]
            holdouts = holdout_corners(self.board, p.touched_corners)
            self.ui.say(f"Board validation: displacement test, then {len(holdouts)} hold-out probe touches "
                        "(checked through PnP and through the corrected depth).")
            self.ports.start_series(len(holdouts))
            self._touch_mode = "holdout"
            displacement, probe = p.run_validation(view, holdouts=holdouts)
            self.ui.show(displacement_table(displacement, "Displacement test (the paper's Table 3), board centre"))
            self.ui.say("PnP path: " + probe_text(probe), style="green" if probe.passed else "red")
            if p.probe_depth is not None:
                self.ui.say("depth path: " + probe_text(p.probe_depth),
                            style="green" if p.probe_depth.passed else "red")
        else:
            self._run_mat_validation()

    def _run_mat_validation(self) -> None:
        self.mat, self._mat_for = None, ()
        if self.validate_on_mat is None:
            raise ProcedureError("this wizard has no mat to validate on")
        provisional = self.procedure.result(allow_failed=True).calibration
        self._touch_mode = "holdout"
        self.mat = self.validate_on_mat(provisional)
        self._mat_for = self._mat_inputs()

    def _mat_inputs(self) -> tuple[object, ...]:
        """What the mat validation validated: redoing any of these makes it stale."""
        p = self.procedure
        return (p.intrinsics, p.hand_eye, p.depth, p.frame_alignment)


def _leave_one_out_spread(board_pts: NDArray[np.float64], min_spread_mm: float = 5.0) -> bool:
    """Whether ≥ 5 touched board points stay non-collinear with any one left out (so the live
    leave-one-out fit is defined)."""
    n = len(board_pts)
    if n < 5:
        return False
    for i in range(n):
        rest = np.delete(board_pts, i, axis=0)
        sv = np.linalg.svd(rest - rest.mean(axis=0), compute_uv=False)
        if sv[1] / np.sqrt(n - 1) < min_spread_mm:
            return False
    return True


__all__ = ["STEPS", "MatValidate", "WizardSettings", "WizardSteps"]
