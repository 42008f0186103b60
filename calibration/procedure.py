"""The calibration procedure, step by step, for the wizard to drive: intrinsics → probe alignment →
hand-eye → depth → gun TCP → validation → result.

Pure orchestration: it talks to the cell only through ``CalibrationPorts``, a Protocol defined here
(the wizard adapts the arm and camera ports to it; the tests adapt the sim), and, for the tool-centre
touches, ``MarkTouchPorts``. Every step can be redone; redoing one discards the steps that depend on
it; one touch of the probe alignment or of the gun TCP can be redone alone. Bad data raises (too few
views found, degenerate touches, narrow pose set); a failed check is reported, and ``result`` refuses
it unless told.

The board's print scale is measured twice: by the probe alignment's free-scale fit (metric, because the
arm is), and by the hand-eye refinement with the scale free (the arm's motions between views are metric
too); the two are independent and their geometric mean is used. With ``use_board_scale``, every PnP
after the alignment uses the board at its measured size:
a 0.2 % print error would otherwise put 0.2 % into every PnP distance, the hand-eye translation and
the depth calibration's reference.

Frames: base, flange, OpenCV camera, board (``calibration.board``); mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardObservation, BoardSpec
from calibration.calibration_file import CellCalibration
from calibration.coverage import Coverage, image_coverage
from calibration.depth_fit import BoardSurface, DepthFit, board_plane_samples, fit_depth_model
from calibration.depth_model import DepthCalibrationError
from calibration.depth_points import points_from_depth
from calibration.detection import BoardNotFound, ChessboardDetector
from calibration.frame_alignment import FrameAlignment, TouchesFlagged, align_touches
from calibration.gates import CheckResult, GateLimits, ValidationRecord
from calibration.hand_eye import (
    HandEyeResult,
    calibrate_hand_eye,
    hand_eye_from_known_board,
    refine_hand_eye,
    solve_board_pose,
)
from calibration.intrinsics import IntrinsicsResult, calibrate_intrinsics
from calibration.procedure_report import procedure_checks, procedure_metrics
from calibration.tool_tcp import TcpFit, TcpTouchFlagged, calibrate_tcp, tcp_touch_orientations
from calibration.transforms import Matrix4, apply, rotation_angle_deg
from calibration.validation import DisplacementReport, ProbeCheck, displacement_test, probe_check


class ProcedureError(ValueError):
    """A step was run out of order, or its data cannot be used."""


class ValidationFailed(ProcedureError):
    """A check failed (the probe check exceeded its tolerance, a touch is flagged, ...); the calibration
    should not be used. ``failed`` lists the failed checks."""

    def __init__(self, message: str, failed: tuple[CheckResult, ...] = ()) -> None:
        super().__init__(message)
        self.failed = failed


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


class MarkTouchPorts(Protocol):
    """Touches of the fixed touch-off mark with a tool's tip, for the tool-centre calibration."""

    def mark_touch(self, tool: str, R_base_tool: NDArray[np.float64], index: int, total: int) -> Matrix4:
        """Bring ``tool``'s tip ("gun" or "probe") onto the mark with the tool at about orientation
        ``R_base_tool`` (3x3, base frame; tool z points into the mark) and return the flange pose the arm
        reports then (4x4, mm). ``index``/``total`` number the touch for the operator (1-based)."""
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
        self.frame_alignment = None
        self._invalidate(hand_eye=self.use_board_scale or self.hand_eye_method == "known_board", depth=True)
        corners = list(corners) if corners is not None else default_touch_corners(self.board)
        board_pts = self._corner_points(corners)
        guesses: list[NDArray[np.float64] | None] = (
            list(apply(T_base_board_guess, board_pts)) if T_base_board_guess is not None else [None] * len(corners))
        touched = np.array([self.ports.probe_touch(c, r, g) for (c, r), g in zip(corners, guesses, strict=True)])
        self.touched_corners = tuple(corners)
        self._alignment_guesses = guesses
        self._touched = touched
        return self._fit_alignment()

    def _corner_points(self, corners: Sequence[tuple[int, int]]) -> NDArray[np.float64]:
        """(N, 3) the named inner corners as printed, at the file's scale (board frame, mm)."""
        shape = self.board_shape()
        return np.array([shape[self.board.corner_index(c, r)] for c, r in corners])

    def _fit_alignment(self) -> FrameAlignment:
        board_pts = self._corner_points(self.touched_corners)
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

    def redo_touch(self, index: int) -> FrameAlignment:
        """Touch alignment corner ``index`` (0-based) again, keep the others, and refit.

        Raises:
            ProcedureError: no alignment yet, or ``index`` out of range.
            FrameAlignmentError: the refit is degenerate.
        """
        self._need(self.frame_alignment, "probe alignment")
        if not 0 <= index < len(self.touched_corners):
            raise ProcedureError(f"there is no touch {index + 1}: the alignment has {len(self.touched_corners)}")
        self._invalidate(hand_eye=self.use_board_scale or self.hand_eye_method == "known_board", depth=True)
        c, r = self.touched_corners[index]
        touched = self._touched.copy()
        touched[index] = self.ports.probe_touch(c, r, self._alignment_guesses[index])
        self._touched = touched
        return self._fit_alignment()

    def check_touches(self) -> None:
        """Refuse a probe alignment that keeps a flagged touch.

        Raises:
            TouchesFlagged: naming the touches (1-based) and their residuals.
        """
        fa = self._need(self.frame_alignment, "probe alignment")
        if fa.flags.any:
            raise TouchesFlagged("probe alignment: " + fa.flags.describe(fa.loo_residuals_mm) + "; redo "
                                 + ("that touch" if len(fa.flags.flagged) == 1 else "those touches"), fa.flags.flagged)

    def run_hand_eye(self, poses: Sequence[Matrix4]) -> HandEyeResult:
        """Capture a board view at each flange pose and solve T_flange_camera by ``hand_eye_method``.

        Raises:
            ProcedureError: intrinsics (or, for "known_board", the frame alignment) not done yet.
            HandEyeError, PoseSetTooNarrow: too few views found, or the poses rotate too little.
        """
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

    def run_depth(self, poses: Sequence[Matrix4], min_views: int = 6) -> DepthFit:
        """Capture the board at each flange pose (several heights) and fit the ToF depth correction
        against the board plane (PnP with the calibrated intrinsics and the board at its measured size).

        Raises:
            ProcedureError: intrinsics not done yet (or, with ``use_board_scale``, the probe alignment).
            DepthCalibrationError: too few views with depth, or too narrow a range of depths.
        """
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
        self.gun_tcp = None
        R_list = list(orientations) if orientations is not None else tcp_touch_orientations(35.0, 12)
        anchors = (list(anchor_orientations) if anchor_orientations is not None
                   else tcp_touch_orientations(0.0, 0, roll_steps_deg=(0.0, 120.0, -120.0)))
        plan = [("gun", R) for R in R_list] + [("probe", R) for R in anchors]
        touches = [(tool, R, ports.mark_touch(tool, R, i, len(plan))) for i, (tool, R) in enumerate(plan, start=1)]
        self._mark_touches = touches
        self._mark_ports = ports
        return self._fit_gun_tcp()

    def _fit_gun_tcp(self) -> TcpFit:
        gun = [F for tool, _, F in self._mark_touches if tool == "gun"]
        anchors = [apply(F @ self.T_flange_probe, np.zeros(3)) for tool, _, F in self._mark_touches if tool == "probe"]
        self.gun_tcp = calibrate_tcp(gun, anchor_points_base_mm=np.array(anchors) if anchors else None,
                                     touch_sigma_mm=self.probe_sigma_mm, anchor_sigma_mm=self.probe_sigma_mm)
        return self.gun_tcp

    def redo_gun_touch(self, index: int) -> TcpFit:
        """Touch the mark again for gun touch ``index`` (0-based, as numbered in the fit), keep the others.

        Raises:
            ProcedureError: no gun TCP touches yet, or ``index`` out of range.
        """
        if not self._mark_touches:
            raise ProcedureError("run the gun TCP step first")
        gun_idx = [i for i, (tool, _, _) in enumerate(self._mark_touches) if tool == "gun"]
        if not 0 <= index < len(gun_idx):
            raise ProcedureError(f"there is no gun touch {index + 1}: the step has {len(gun_idx)}")
        k = gun_idx[index]
        tool, R, _ = self._mark_touches[k]
        assert self._mark_ports is not None
        self._mark_touches[k] = (tool, R, self._mark_ports.mark_touch(tool, R, index + 1, len(self._mark_touches)))
        return self._fit_gun_tcp()

    def check_gun_touches(self) -> None:
        """Refuse a gun TCP fit that keeps a flagged touch.

        Raises:
            TcpTouchFlagged: naming the touches (1-based) and their residuals.
        """
        fit = self._need(self.gun_tcp, "gun TCP")
        if fit.flags.any:
            raise TcpTouchFlagged("gun TCP: " + fit.flags.describe(fit.loo_residuals_mm) + "; redo "
                                  + ("that touch" if len(fit.flags.flagged) == 1 else "those touches"),
                                  fit.flags.flagged)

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
        depth_path = self._corners_through_depth(base_view, base_obs, idx)
        probe = np.array([self.ports.probe_touch(c, r, v) for (c, r), v in zip(holdouts, vision, strict=True)])
        self.ports.move_flange(np.asarray(T_base_flange_view, float))  # back to the view pose, clear of the board
        self.probe = probe_check(vision, probe, tolerance_mm=self.tolerance_mm)
        if depth_path is not None and np.all(np.isfinite(depth_path)):
            self.probe_depth = probe_check(depth_path, probe, tolerance_mm=self.limits.board_depth_probe_max_mm)
        return self.displacement, self.probe

    def _corners_through_depth(self, view: CalibrationView, obs: BoardObservation, idx: Sequence[int]
                               ) -> NDArray[np.float64] | None:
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
