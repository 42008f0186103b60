"""The calibration procedure, step by step, for the wizard to drive: intrinsics → probe alignment →
hand-eye → depth → gun TCP → validation → result.

Pure orchestration: it talks to the cell only through ``CalibrationPorts``, a Protocol of
``calibration.procedure_ports`` (the wizard adapts the arm and camera ports to it; the tests adapt the
sim), and, for the tool-centre touches, ``MarkTouchPorts``. Every step can be redone; redoing one
discards the steps that depend on it; one touch of the probe alignment or of the gun TCP can be redone
alone. Bad data raises (too few views found, degenerate touches, narrow pose set); a failed check is
reported, and ``result`` refuses it unless told.

The board's print scale is measured twice: by the probe alignment's free-scale fit (metric, because the
arm is), and by the hand-eye refinement with the scale free (the arm's motions between views are metric
too); the two are independent and their geometric mean is used. With ``use_board_scale``, every PnP
after the alignment uses the board at its measured size:
a 0.2 % print error would otherwise put 0.2 % into every PnP distance, the hand-eye translation and
the depth calibration's reference.

This module keeps the procedure's state, the helpers its steps share and the result; the steps' work is in
``calibration.procedure_camera_steps`` (intrinsics, hand-eye, depth), ``calibration.procedure_touch_steps``
(probe alignment, gun TCP) and ``calibration.procedure_validation``, its report in
``calibration.procedure_report``.

Frames: base, flange, OpenCV camera, board (``calibration.board``); mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration import procedure_camera_steps, procedure_touch_steps, procedure_validation
from calibration.board import BoardObservation, BoardSpec
from calibration.calibration_file import CellCalibration
from calibration.coverage import Coverage, image_coverage
from calibration.depth_fit import BoardSurface, DepthFit
from calibration.detection import ChessboardDetector
from calibration.frame_alignment import FrameAlignment
from calibration.gates import CheckResult, GateLimits, ValidationRecord
from calibration.hand_eye import HandEyeResult, solve_board_pose
from calibration.intrinsics import IntrinsicsResult
from calibration.procedure_ports import (
    CalibrationOutcome,
    CalibrationPorts,
    CalibrationView,
    MarkTouchPorts,
    ProcedureError,
    ValidationFailed,
)
from calibration.procedure_report import procedure_checks, procedure_metrics
from calibration.tool_tcp import TcpFit
from calibration.touch_corners import default_touch_corners, holdout_corners
from calibration.transforms import Matrix4, apply, rotation_angle_deg
from calibration.validation import DisplacementReport, ProbeCheck


@dataclass
class CalibrationProcedure:
    """The wizard's calibration state machine. Call the ``run_*`` steps in order; each can be repeated.

    ``hand_eye_method``: "refined" (default: PARK/DANIILIDIS, cross-checked, then joint reprojection
    refinement), "park+daniilidis", or "known_board" (the paper's; needs the frame alignment, and
    ``use_depth`` makes it replace the PnP distance with the measured depth). ``reuse_intrinsic_views``
    adds the intrinsic views (taken at known flange poses too) to the hand-eye data. ``probe_sigma_mm`` is
    the expected touch noise; ``tolerance_mm`` the probe check's pass limit; a frame is refused when the
    flange pose read back after it differs by more than ``settle_tolerance_mm``/``_deg``. ``on_view``
    is called after each intrinsic view with (index, board found, coverage so far) for the wizard.
    ``use_board_scale``: PnP uses the board at the size the probe alignment measured. ``limits``: what
    the checks are judged against (``calibration.gates``). ``T_flange_gun`` is the gun's drawing until
    the gun TCP step measures it.
    """

    ports: CalibrationPorts
    board: BoardSpec
    T_flange_probe: Matrix4
    T_flange_gun: Matrix4
    hand_eye_method: str = "refined"
    use_depth: bool = False
    reuse_intrinsic_views: bool = True
    probe_sigma_mm: float = 0.3
    tolerance_mm: float = 2.0
    settle_tolerance_mm: float = 0.2
    settle_tolerance_deg: float = 0.02
    detector: ChessboardDetector | None = None
    on_view: Callable[[int, bool, Coverage | None], None] | None = None
    use_board_scale: bool = True
    limits: GateLimits = field(default_factory=GateLimits)

    intrinsics: IntrinsicsResult | None = field(default=None, init=False)
    frame_alignment: FrameAlignment | None = field(default=None, init=False)
    hand_eye: HandEyeResult | None = field(default=None, init=False)
    depth: DepthFit | None = field(default=None, init=False)
    gun_tcp: TcpFit | None = field(default=None, init=False)
    displacement: DisplacementReport | None = field(default=None, init=False)
    probe: ProbeCheck | None = field(default=None, init=False)
    probe_depth: ProbeCheck | None = field(default=None, init=False)
    touched_corners: tuple[tuple[int, int], ...] = field(default=(), init=False)
    board_scale: float = field(default=1.0, init=False)
    board_scale_std: float = field(default=float("nan"), init=False)
    board_scale_touch: float = field(default=1.0, init=False)
    board_scale_hand_eye: float | None = field(default=None, init=False)
    _touched: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)), init=False)
    _alignment_guesses: list[NDArray[np.float64] | None] = field(default_factory=list, init=False)
    _mark_touches: list[tuple[str, NDArray[np.float64], Matrix4]] = field(default_factory=list, init=False)
    _mark_ports: MarkTouchPorts | None = field(default=None, init=False)
    _views: list[CalibrationView] = field(default_factory=list, init=False)
    _observations: list[BoardObservation] = field(default_factory=list, init=False)
    _serial: str | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if self.hand_eye_method not in ("refined", "park+daniilidis", "known_board"):
            raise ProcedureError(f"unknown hand-eye method {self.hand_eye_method!r}")
        if self.detector is None:
            self.detector = ChessboardDetector(self.board)

    # -- helpers ---------------------------------------------------------------------------------
    def _detect(self, view: CalibrationView) -> BoardObservation:
        assert self.detector is not None
        return self.detector.detect(view.rgb)

    def _capture(self, pose: Matrix4) -> CalibrationView:
        """Capture at ``pose``; refuse the frame if the arm moved while it was taken (the pose read back
        afterwards differs from the one reported with the frame by more than ``settle_tolerance_mm``)."""
        view = self.ports.capture_view(np.asarray(pose, float))
        after = np.asarray(self.ports.flange_pose(), float)
        moved = float(np.linalg.norm(after[:3, 3] - view.T_base_flange[:3, 3]))
        turned = rotation_angle_deg(after[:3, :3], view.T_base_flange[:3, :3])
        if moved > self.settle_tolerance_mm or turned > self.settle_tolerance_deg:
            raise ProcedureError(f"the arm moved during a capture ({moved:.2f} mm, {turned:.3f}°): "
                                 "let it settle before capturing")
        self._check_serial(view)
        return view

    def _check_serial(self, view: CalibrationView) -> None:
        if self._serial is None:
            self._serial = view.serial
        elif view.serial != self._serial:
            raise ProcedureError(f"camera changed during calibration: {self._serial!r} then {view.serial!r}")

    def _need(self, value: Any, step: str) -> Any:
        if value is None:
            raise ProcedureError(f"run the {step} step first")
        return value

    def board_shape(self) -> NDArray[np.float64]:
        """(N, 3) the board's inner corners as printed, at the file's scale (board frame, mm): the shape the
        intrinsics step refined (bow, corner jitter) when it did, else the file's flat grid."""
        shape = None if self.intrinsics is None else self.intrinsics.object_points
        if shape is None or shape.shape != (self.board.n_corners, 3):
            return self.board.corner_points()
        return np.asarray(shape, dtype=float)

    def metric_corner_points(self) -> NDArray[np.float64]:
        """(N, 3) the board's inner corners in the board frame as printed and at its measured size (mm)."""
        return self.board_shape() * self.board_scale

    def _metric(self, obs: BoardObservation) -> BoardObservation:
        """The observation with the board's corners as printed and at its measured size (the refined
        shape and the print scale applied). A partial view (fewer corners) gets the scale only."""
        if obs.object_points.shape == (self.board.n_corners, 3) and np.allclose(obs.object_points,
                                                                                self.board.corner_points()):
            return BoardObservation(self.metric_corner_points(), obs.image_points, obs.canonical)
        if self.board_scale == 1.0:
            return obs
        return BoardObservation(obs.object_points * self.board_scale, obs.image_points, obs.canonical)

    def board_surface(self) -> BoardSurface:
        """The board's real surface at its measured size, for the depth step's reference."""
        return BoardSurface.from_corners(self.metric_corner_points(), self.board.cols, self.board.rows)

    def _board_corners_base(self, view: CalibrationView, obs: BoardObservation | None = None) -> NDArray[np.float64]:
        """(N, 3) board corners in base as the vision chain sees them in ``view`` (PnP)."""
        intr = self._need(self.intrinsics, "intrinsics").intrinsics
        X = self._need(self.hand_eye, "hand-eye").T_flange_camera
        T_cb = solve_board_pose(self._metric(obs or self._detect(view)), intr)
        return apply(view.T_base_flange @ X @ T_cb, self.metric_corner_points())

    def _invalidate(self, *, hand_eye: bool = False, depth: bool = False) -> None:
        """Drop the validation (and, when asked, the hand-eye and the depth) after an input changed."""
        self.displacement = self.probe = self.probe_depth = None
        if hand_eye:
            self.hand_eye = None
        if depth:
            self.depth = None

    # -- steps -----------------------------------------------------------------------------------
    def run_intrinsics(self, poses: Sequence[Matrix4], min_views: int = 6) -> IntrinsicsResult:
        """Capture a view at each flange pose, find the board, calibrate. Views without a complete board
        are skipped (reported through ``on_view``). Redoing discards hand-eye and validation.

        Raises:
            IntrinsicsError: fewer than ``min_views`` usable views, or the fit failed.
        """
        return procedure_camera_steps.run_intrinsics(self, poses, min_views)

    def coverage(self) -> Coverage | None:
        """Image coverage of the intrinsic views found so far (None before the first)."""
        if not self._views:
            return None
        h, w = self._views[0].rgb.shape[:2]
        return image_coverage([o.image_points for o in self._observations], (w, h))

    def run_frame_alignment(self, corners: Sequence[tuple[int, int]] | None = None,
                            T_base_board_guess: Matrix4 | None = None) -> FrameAlignment:
        """Touch the given board corners (default: a spread 5x5 grid) and fit T_base_board.

        The fit's free scale is the board's measured print scale; with ``use_board_scale`` the rigid fit
        is made on the board at that size, and the hand-eye (which uses it) is discarded too. Touches
        beyond the limit are flagged in the result (``flags``); ``redo_touch`` redoes one.

        Raises:
            FrameAlignmentError: too few or degenerate touches.
        """
        return procedure_touch_steps.run_frame_alignment(self, corners, T_base_board_guess)

    def redo_touch(self, index: int) -> FrameAlignment:
        """Touch alignment corner ``index`` (0-based) again, keep the others, and refit.

        Raises:
            ProcedureError: no alignment yet, or ``index`` out of range.
            FrameAlignmentError: the refit is degenerate.
        """
        return procedure_touch_steps.redo_touch(self, index)

    def check_touches(self) -> None:
        """Refuse a probe alignment that keeps a flagged touch.

        Raises:
            TouchesFlagged: naming the touches (1-based) and their residuals.
        """
        procedure_touch_steps.check_touches(self)

    def run_hand_eye(self, poses: Sequence[Matrix4]) -> HandEyeResult:
        """Capture a board view at each flange pose and solve T_flange_camera by ``hand_eye_method``.

        Raises:
            ProcedureError: intrinsics (or, for "known_board", the frame alignment) not done yet.
            HandEyeError, PoseSetTooNarrow: too few views found, or the poses rotate too little.
        """
        return procedure_camera_steps.run_hand_eye(self, poses)

    def run_depth(self, poses: Sequence[Matrix4], min_views: int = 6) -> DepthFit:
        """Capture the board at each flange pose (several heights) and fit the ToF depth correction
        against the board plane (PnP with the calibrated intrinsics and the board at its measured size).

        Raises:
            ProcedureError: intrinsics not done yet (or, with ``use_board_scale``, the probe alignment).
            DepthCalibrationError: too few views with depth, or too narrow a range of depths.
        """
        return procedure_camera_steps.run_depth(self, poses, min_views)

    def run_gun_tcp(self, ports: MarkTouchPorts, orientations: Sequence[NDArray[np.float64]] | None = None,
                    anchor_orientations: Sequence[NDArray[np.float64]] | None = None) -> TcpFit:
        """Touch the fixed mark with the gun's nose at each orientation (default: 3 tool-down, 12 tilted
        35°) and fit the gun's TCP. ``anchor_orientations``: touches of the same mark with the probe
        (default: 3 tool-down turns), which pin the mark's position down at the working orientation: the
        gun is then measured relative to the probe where both work, tool-down, so the arm's kinematic
        error there is common to both and cancels (on the sim's worlds: gun TCP error ≤ 0.31 mm with the
        anchors, up to 0.60 mm without).

        Raises:
            TcpCalibrationError: too few touches, or too little rotation between them.
        """
        return procedure_touch_steps.run_gun_tcp(self, ports, orientations, anchor_orientations)

    def redo_gun_touch(self, index: int) -> TcpFit:
        """Touch the mark again for gun touch ``index`` (0-based, as numbered in the fit), keep the others.

        Raises:
            ProcedureError: no gun TCP touches yet, or ``index`` out of range.
        """
        return procedure_touch_steps.redo_gun_touch(self, index)

    def check_gun_touches(self) -> None:
        """Refuse a gun TCP fit that keeps a flagged touch.

        Raises:
            TcpTouchFlagged: naming the touches (1-based) and their residuals.
        """
        procedure_touch_steps.check_gun_touches(self)

    @property
    def T_flange_gun_measured(self) -> Matrix4:
        """The gun's TCP: measured when the gun TCP step ran, else the drawing's."""
        if self.gun_tcp is None:
            return np.asarray(self.T_flange_gun, float)
        return self.gun_tcp.T_flange_tool(self.T_flange_gun)

    def run_validation(
        self,
        T_base_flange_view: Matrix4,
        displacements_mm: Sequence[Sequence[float]] = ((50.0, 0.0, 0.0), (0.0, 60.0, 0.0), (0.0, 0.0, 50.0)),
        holdouts: Sequence[tuple[int, int]] | None = None,
    ) -> tuple[DisplacementReport, ProbeCheck]:
        """The displacement test at ``T_base_flange_view`` and the probe check at ≥ 9 hold-out corners.

        Displacement test: the board is measured from the view pose, then from poses shifted by each
        commanded displacement; both measurements are expressed through the FIRST camera pose (as if the
        camera had stayed and the board moved), so the measured displacement should be minus the commanded.

        Raises:
            ProcedureError: earlier steps missing.
            ValidationError: fewer than 9 hold-outs.
        """
        return procedure_validation.run_validation(self, T_base_flange_view, displacements_mm, holdouts)

    # -- result ----------------------------------------------------------------------------------
    def metrics(self) -> dict[str, Any]:
        """The metrics dict (JSON-serialisable): what the procedure itself measured, no ground truth."""
        return procedure_metrics(self)

    def checks(self) -> tuple[CheckResult, ...]:
        """The gates for what has been run (a step not run has no check: ``check_validated`` then names it
        missing). Limits from ``limits``."""
        return procedure_checks(self)

    def result(self, allow_failed: bool = False) -> CalibrationOutcome:
        """The CellCalibration (with the depth model, the measured gun TCP and the validation record of
        ``checks``) and its metrics.

        Raises:
            ProcedureError: a step is missing.
            ValidationFailed: a check failed (unless ``allow_failed``); the probe check's message names
                its error and tolerance.
        """
        intr = self._need(self.intrinsics, "intrinsics")
        he = self._need(self.hand_eye, "hand-eye")
        probe = self._need(self.probe, "validation")
        record = ValidationRecord(self.checks())
        if not allow_failed and not record.passed:
            reasons = []
            if not probe.passed:
                reasons.append(f"probe check failed: max error {probe.max_mm:.2f} mm exceeds "
                               f"{probe.tolerance_mm:.2f} mm (RMS {probe.rms_mm:.2f} mm)")
            reasons += [c.describe() for c in record.failed if c.name != "board.probe_max_mm"]
            raise ValidationFailed("; ".join(reasons), record.failed)
        board = self.frame_alignment.T_base_board if self.frame_alignment is not None else he.T_base_board
        metrics = self.metrics()
        cal = CellCalibration(
            camera_serial=self._serial or "unknown", intrinsics=intr.intrinsics,
            T_flange_camera=np.array(he.T_flange_camera), T_flange_probe=np.array(self.T_flange_probe, float),
            T_flange_gun=np.array(self.T_flange_gun_measured, float),
            T_base_board=None if board is None else np.array(board), metrics=metrics,
            depth_model=None if self.depth is None else self.depth.model, validation=record,
        )
        return CalibrationOutcome(cal, metrics)


__all__ = [
    "CalibrationOutcome", "CalibrationPorts", "CalibrationProcedure", "CalibrationView", "MarkTouchPorts",
    "ProcedureError", "ValidationFailed", "default_touch_corners", "holdout_corners",
]
