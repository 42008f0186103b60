"""The calibration procedure, step by step, for the wizard to drive: intrinsics → probe alignment →
hand-eye → validation → result.

Pure orchestration: it talks to the cell only through ``CalibrationPorts``, a Protocol defined here
(the wizard adapts the arm and camera ports to it; the tests adapt the sim). Every step can be redone;
redoing one discards the steps that depend on it. Bad data raises (too few views found, degenerate
touches, narrow pose set); a failed validation is reported, and ``result`` refuses it unless told.

Frames: base, flange, OpenCV camera, board (``calibration.board``); mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardObservation, BoardSpec
from calibration.calibration_file import CellCalibration
from calibration.coverage import Coverage, image_coverage
from calibration.detection import BoardNotFound, ChessboardDetector
from calibration.frame_alignment import FrameAlignment, align_touches
from calibration.hand_eye import (
    HandEyeResult,
    calibrate_hand_eye,
    hand_eye_from_known_board,
    refine_hand_eye,
    solve_board_pose,
)
from calibration.intrinsics import IntrinsicsResult, calibrate_intrinsics
from calibration.transforms import Matrix4, apply, rotation_angle_deg
from calibration.validation import DisplacementReport, ProbeCheck, displacement_test, probe_check


class ProcedureError(ValueError):
    """A step was run out of order, or its data cannot be used."""


class ValidationFailed(ProcedureError):
    """The probe check exceeded its tolerance; the calibration should not be used."""


@dataclass(frozen=True)
class CalibrationView:
    """One camera frame for calibration: BGR (H, W, 3) uint8, optional registered depth (H, W) uint16 mm,
    the camera serial, and the flange pose the ARM REPORTED when the frame was taken (4x4, mm)."""

    rgb: NDArray[np.uint8]
    T_base_flange: Matrix4
    serial: str
    depth: NDArray[np.uint16] | None = None


class CalibrationPorts(Protocol):
    """What the procedure needs of the cell. Poses are T_base_flange (4x4, mm)."""

    def capture_view(self, T_base_flange: Matrix4) -> CalibrationView:
        """Move the flange to ``T_base_flange``, let it settle, take a frame, report the actual pose."""
        ...

    def move_flange(self, T_base_flange: Matrix4) -> None:
        """Move the flange to ``T_base_flange`` (straight line) and return once there."""
        ...

    def flange_pose(self) -> Matrix4:
        """The flange pose the arm reports now."""
        ...

    def probe_touch(self, col: int, row: int, guess_base_mm: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """Touch inner corner (col, row) of the board with the probe (guided by ``guess_base_mm`` if
        known) and return the probe TCP position the arm reports, base frame, mm (3,)."""
        ...


@dataclass(frozen=True)
class CalibrationOutcome:
    calibration: CellCalibration
    metrics: dict[str, Any]


def default_touch_corners(board: BoardSpec, n_cols: int = 5, n_rows: int = 5) -> list[tuple[int, int]]:
    """A grid of corners spread over the whole board (outermost included), for the frame alignment."""
    cols = sorted({round(float(c)) for c in np.linspace(0, board.cols - 1, n_cols)})
    rows = sorted({round(float(r)) for r in np.linspace(0, board.rows - 1, n_rows)})
    return [(c, r) for r in rows for c in cols]


def holdout_corners(board: BoardSpec, used: Sequence[tuple[int, int]], n: int = 9) -> list[tuple[int, int]]:
    """``n`` corners spread over the board, avoiding ``used`` ones where possible."""
    taken = set(used)
    free = [(c, r) for r in range(board.rows) for c in range(board.cols) if (c, r) not in taken]
    pool = free if len(free) >= n else [(c, r) for r in range(board.rows) for c in range(board.cols)]
    pts = np.array(pool, dtype=float)
    chosen = [int(np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))]
    while len(chosen) < n:  # farthest-point sampling: spread over the board
        d = np.min(np.linalg.norm(pts[:, None, :] - pts[chosen][None, :, :], axis=2), axis=1)
        chosen.append(int(np.argmax(d)))
    return [pool[i] for i in chosen]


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

    intrinsics: IntrinsicsResult | None = field(default=None, init=False)
    frame_alignment: FrameAlignment | None = field(default=None, init=False)
    hand_eye: HandEyeResult | None = field(default=None, init=False)
    displacement: DisplacementReport | None = field(default=None, init=False)
    probe: ProbeCheck | None = field(default=None, init=False)
    touched_corners: tuple[tuple[int, int], ...] = field(default=(), init=False)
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

    def _board_corners_base(self, view: CalibrationView) -> NDArray[np.float64]:
        """(N, 3) board corners in base as the vision chain sees them in ``view``."""
        intr = self._need(self.intrinsics, "intrinsics").intrinsics
        X = self._need(self.hand_eye, "hand-eye").T_flange_camera
        T_cb = solve_board_pose(self._detect(view), intr)
        return apply(view.T_base_flange @ X @ T_cb, self.board.corner_points())

    # -- steps -----------------------------------------------------------------------------------
    def run_intrinsics(self, poses: Sequence[Matrix4], min_views: int = 6) -> IntrinsicsResult:
        """Capture a view at each flange pose, find the board, calibrate. Views without a complete board
        are skipped (reported through ``on_view``). Redoing discards hand-eye and validation.

        Raises:
            IntrinsicsError: fewer than ``min_views`` usable views, or the fit failed.
        """
        self.intrinsics = self.hand_eye = self.displacement = self.probe = None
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

    def coverage(self) -> Coverage | None:
        """Image coverage of the intrinsic views found so far (None before the first)."""
        if not self._views:
            return None
        h, w = self._views[0].rgb.shape[:2]
        return image_coverage([o.image_points for o in self._observations], (w, h))

    def run_frame_alignment(self, corners: Sequence[tuple[int, int]] | None = None,
                            T_base_board_guess: Matrix4 | None = None) -> FrameAlignment:
        """Touch the given board corners (default: a spread 5x5 grid) and fit T_base_board.

        Raises:
            FrameAlignmentError: too few or degenerate touches.
        """
        self.frame_alignment = self.displacement = self.probe = None
        if self.hand_eye_method == "known_board":
            self.hand_eye = None
        corners = list(corners) if corners is not None else default_touch_corners(self.board)
        board_pts = np.array([self.board.corner_points()[self.board.corner_index(c, r)] for c, r in corners])
        guesses = apply(T_base_board_guess, board_pts) if T_base_board_guess is not None else [None] * len(corners)
        touched = np.array([self.ports.probe_touch(c, r, g) for (c, r), g in zip(corners, guesses, strict=True)])
        self.frame_alignment = align_touches(board_pts, touched, probe_sigma_mm=self.probe_sigma_mm)
        self.touched_corners = tuple(corners)
        return self.frame_alignment

    def run_hand_eye(self, poses: Sequence[Matrix4]) -> HandEyeResult:
        """Capture a board view at each flange pose and solve T_flange_camera by ``hand_eye_method``.

        Raises:
            ProcedureError: intrinsics (or, for "known_board", the frame alignment) not done yet.
            HandEyeError, PoseSetTooNarrow: too few views found, or the poses rotate too little.
        """
        intr = self._need(self.intrinsics, "intrinsics").intrinsics
        self.hand_eye = self.displacement = self.probe = None  # a failed redo leaves the step undone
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
            T_cb = [solve_board_pose(o, intr, d if self.use_depth else None)
                    for o, d in zip(observations, depths, strict=True)]
            self.hand_eye = hand_eye_from_known_board(fa.T_base_board, flanges, T_cb)
            return self.hand_eye
        T_cb = [solve_board_pose(o, intr) for o in observations]
        result = calibrate_hand_eye(flanges, T_cb)
        if self.hand_eye_method == "refined":
            result = refine_hand_eye(result, flanges, observations, intr)
        self.hand_eye = result
        return result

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
        self._need(self.hand_eye, "hand-eye")
        intr = self._need(self.intrinsics, "intrinsics").intrinsics
        self.displacement = self.probe = None
        X = self.hand_eye.T_flange_camera  # type: ignore[union-attr]
        base_view = self._capture(T_base_flange_view)
        T_base_cam0 = base_view.T_base_flange @ X
        centre = self.board.corner_index(self.board.cols // 2, self.board.rows // 2)
        obj = self.board.corner_points()[centre]
        p0 = apply(T_base_cam0 @ solve_board_pose(self._detect(base_view), intr), obj)
        originals, moved, commanded = [], [], []
        for d in displacements_mm:
            shifted = np.array(T_base_flange_view, dtype=float)
            shifted[:3, 3] += np.asarray(d, float)
            view = self._capture(shifted)
            T_cb = solve_board_pose(self._detect(view), intr)
            originals.append(p0)
            moved.append(apply(T_base_cam0 @ T_cb, obj))
            commanded.append(-(view.T_base_flange[:3, 3] - base_view.T_base_flange[:3, 3]))
        self.displacement = displacement_test(np.array(originals), np.array(moved), np.array(commanded))

        holdouts = list(holdouts) if holdouts is not None else holdout_corners(self.board, self.touched_corners)
        vision_all = self._board_corners_base(base_view)
        idx = [self.board.corner_index(c, r) for c, r in holdouts]
        vision = vision_all[idx]
        probe = np.array([self.ports.probe_touch(c, r, v) for (c, r), v in zip(holdouts, vision, strict=True)])
        self.ports.move_flange(np.asarray(T_base_flange_view, float))  # back to the view pose, clear of the board
        self.probe = probe_check(vision, probe, tolerance_mm=self.tolerance_mm)
        return self.displacement, self.probe

    # -- result ----------------------------------------------------------------------------------
    def metrics(self) -> dict[str, Any]:
        """The metrics dict (JSON-serialisable): what the procedure itself measured, no ground truth."""
        out: dict[str, Any] = {}
        if self.intrinsics is not None:
            r = self.intrinsics
            m: dict[str, Any] = {"rms_px": r.rms_px, "mean_abs_error_px": list(r.mean_abs_error_px),
                                 "views": len(r.views), "rejected_views": [v.index for v in r.rejected],
                                 "coefficients": {k: list(v) for k, v in r.coefficients.items()}}
            out["intrinsics"] = m
        if self.frame_alignment is not None:
            fa = self.frame_alignment
            m = {"touches": int(fa.residuals_mm.size), "rms_mm": fa.rms_mm, "loo_rms_mm": fa.loo_rms_mm,
                 "scale": fa.scale, "scale_suspect": fa.scale_suspect, "message": fa.message}
            out["frame_alignment"] = m
        if self.hand_eye is not None:
            he = self.hand_eye
            m = {"method": he.method, "disagreement_mm": he.disagreement_mm, "disagreement_deg": he.disagreement_deg,
                 "board_scatter_mm": he.board_scatter_mm, "board_scatter_deg": he.board_scatter_deg,
                 "reprojection_rms_px": he.reprojection_rms_px, "warnings": list(he.warnings)}
            if he.rotation_spread is not None:
                m["rotation_spread_deg"] = he.rotation_spread.max_pair_deg
            out["hand_eye"] = m
        if self.displacement is not None or self.probe is not None:
            out["validation"] = {
                "displacement": self.displacement.as_dict() if self.displacement else None,
                "probe": self.probe.as_dict() if self.probe else None,
            }
        return out

    def result(self, allow_failed: bool = False) -> CalibrationOutcome:
        """The CellCalibration and its metrics.

        Raises:
            ProcedureError: a step is missing.
            ValidationFailed: the probe check failed (unless ``allow_failed``).
        """
        intr = self._need(self.intrinsics, "intrinsics")
        he = self._need(self.hand_eye, "hand-eye")
        probe = self._need(self.probe, "validation")
        if not probe.passed and not allow_failed:
            raise ValidationFailed(f"probe check failed: max error {probe.max_mm:.2f} mm exceeds "
                                   f"{probe.tolerance_mm:.2f} mm (RMS {probe.rms_mm:.2f} mm)")
        board = self.frame_alignment.T_base_board if self.frame_alignment is not None else he.T_base_board
        metrics = self.metrics()
        cal = CellCalibration(
            camera_serial=self._serial or "unknown", intrinsics=intr.intrinsics,
            T_flange_camera=np.array(he.T_flange_camera), T_flange_probe=np.array(self.T_flange_probe, float),
            T_flange_gun=np.array(self.T_flange_gun, float),
            T_base_board=None if board is None else np.array(board), metrics=metrics,
        )
        return CalibrationOutcome(cal, metrics)


__all__ = [
    "CalibrationOutcome", "CalibrationPorts", "CalibrationProcedure", "CalibrationView",
    "ProcedureError", "ValidationFailed", "default_touch_corners", "holdout_corners",
]
