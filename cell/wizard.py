"""The calibration wizard: guided steps over ``calibration.procedure``, on the cell's device ports.

Steps: 0. locate the board (one frame from where the arm is, PnP with the starting calibration);
1. intrinsics (views planned from that guess; coverage and per-view errors as they come in);
2. probe alignment (freedrive touches of board corners; live leave-one-out residuals; the board's print
scale); 3. hand-eye; 4. depth (the board from several heights: the ToF correction); 5. gun TCP (the
gun's nose on the touch-off mark from 15 orientations); 6. board validation (displacement test and
hold-out probe check, through PnP and through the corrected depth); 7. mat validation (the board taken
away: the displacement test and the probe check at the mat's crossings, through the cell's vision on
corrected depth); then save.

A touch whose residual exceeds its limit is flagged and named: interactively the operator redoes that
one touch (``t N``) without redoing the rest; non-interactively the step fails. Every check is judged
against its limit (``calibration.gates``) and recorded in the file with its figure and the time.

Interactively, after each step the operator presses Enter to go on, 'r' to redo it, a step number to
redo that step, or 'q' to abort; at the end 's' saves atomically (``save_calibration``, which keeps
the file it replaces as ``<name>.<n>``). Aborting, or any failed check, never touches the existing
file. Non-interactively (``--sim``) the steps run in order, each once, and the file is saved only if
every check passed.

Frames: base, flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardSpec
from calibration.calibration_file import CellCalibration, save_calibration
from calibration.coverage import Coverage
from calibration.depth_model import DepthCalibrationError
from calibration.detection import BoardNotFound, ChessboardDetector
from calibration.frame_alignment import FrameAlignment, FrameAlignmentError, TouchesFlagged, align_touches
from calibration.gates import REQUIRED_CHECKS, CheckResult, GateLimits, ValidationRecord
from calibration.hand_eye import HandEyeError, solve_board_pose
from calibration.intrinsics import IntrinsicsError
from calibration.local_correction import LocalCorrectionError
from calibration.procedure import (
    CalibrationOutcome,
    CalibrationProcedure,
    ProcedureError,
    default_touch_corners,
    holdout_corners,
)
from calibration.tool_tcp import TcpCalibrationError, TcpTouchFlagged, tcp_touch_orientations
from calibration.transforms import Matrix4
from calibration.validation import ValidationError
from calibration.view_planning import (
    ViewSpec,
    depth_views,
    hand_eye_views,
    intrinsics_views,
    plan_flange_poses,
)
from cell.wizard_ports import ArmCameraPorts, TouchRequest, WizardAborted
from cell.wizard_report import (
    alignment_text,
    coverage_text,
    depth_text,
    displacement_table,
    flagged_text,
    gun_tcp_text,
    hand_eye_text,
    intrinsics_text,
    probe_text,
    touch_text,
)
from cell.wizard_ui import ConsoleUI
from cell.wizard_validate import MatValidation, MatValidationError
from drivers.errors import DeviceError
from motion.stations import StationUnreachableError
from vision.capture import CameraIntrinsics

STEPS = ("intrinsics", "probe alignment", "hand-eye", "depth", "gun TCP", "board validation", "mat validation")
STEP_KEYS = tuple(str(i) for i in range(1, len(STEPS) + 1))
# What a failing step raises: shown to the operator, who may redo the step (or aborts, in --sim).
STEP_ERRORS = (ProcedureError, IntrinsicsError, HandEyeError, FrameAlignmentError, ValidationError, BoardNotFound,
               DepthCalibrationError, TcpCalibrationError, MatValidationError, LocalCorrectionError,
               StationUnreachableError, DeviceError)
FLAGGED = (TouchesFlagged, TcpTouchFlagged)
MatValidate = Callable[[CellCalibration], MatValidation]
"""Runs the mat validation for a calibration (the board taken away, the arm over the mat)."""


class WizardFailed(RuntimeError):
    """A step failed with nobody to redo it (non-interactive mode); nothing was saved."""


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


@dataclass(frozen=True)
class WizardResult:
    """What the wizard ended with: the saved path (None if nothing was saved), the outcome (None if the
    steps did not all complete), the metrics (with a simulator's error figures when one scored them),
    whether every check passed, the mat validation (None if it did not run), and the checks."""

    saved: Path | None
    outcome: CalibrationOutcome | None
    metrics: dict[str, Any]
    passed: bool
    mat: MatValidation | None = None
    checks: tuple[CheckResult, ...] = ()


class CalibrationWizard:
    """Drives ``CalibrationProcedure`` through ``ArmCameraPorts`` with a terminal UI.

    ``initial`` is the calibration the cell starts from (the current file, or the sim's drawings): its
    intrinsics and hand-eye plan the views, its probe offset is kept and its gun offset is where the gun
    TCP step starts from. ``evaluate`` (from a simulator's evaluation only) adds error figures against
    its truth to the reported metrics; the saved file never holds them. ``validate_on_mat`` runs the mat
    validation for a calibration (None: the step cannot run, and nothing is saved).
    """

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

    def _done(self, step: int) -> bool:
        p = self.procedure
        if step == len(STEPS) - 1:
            return self.mat is not None and all(a is b for a, b in zip(self._mat_for, self._mat_inputs(), strict=True))
        return (p.intrinsics, p.frame_alignment, p.hand_eye, p.depth, p.gun_tcp, p.probe)[step] is not None

    def _next_step(self) -> int:
        return next((i for i in range(len(STEPS)) if not self._done(i)), len(STEPS))

    def _choose(self, prompt: str, allowed: str, touches: int = 0) -> str:
        """Ask until the answer is '' (go on), one of ``allowed``, a step number, or (with ``touches``)
        't N' for a touch 1..touches."""
        while True:
            answer = self.ui.ask(prompt)
            if answer in ("", *allowed) or answer in STEP_KEYS:
                return answer
            if touches and _touch_number(answer, touches) is not None:
                return answer
            self.ui.say(f"'{answer}' is not an option.")

    def _redo_flagged(self, step: int, exc: TouchesFlagged | TcpTouchFlagged) -> int | None:
        """Interactively redo flagged touches one at a time until none is left (returns None: the step is
        done) or the operator goes elsewhere (returns that step)."""
        p = self.procedure
        while True:
            total = len(p.touched_corners) if step == 1 else int(p.gun_tcp.residuals_mm.size) if p.gun_tcp else 0
            self.ui.say(flagged_text(exc), style="red")
            worst = exc.flagged[0] + 1
            answer = self._choose(f"t {worst} redoes touch {worst} (t N any touch); r redoes the whole step; "
                                  f"1-{len(STEPS)} goes to a step; q aborts:", "rq", touches=total)
            number = _touch_number(answer, total)
            if number is None:
                return self._after(answer, step, failed=True)
            if step == 1:
                self.ports.start_series(total)
                self.ui.say(alignment_text(p.redo_touch(number - 1)))
            else:
                self.ui.say(gun_tcp_text(p.redo_gun_touch(number - 1), self.initial.T_flange_gun))
            try:
                p.check_touches() if step == 1 else p.check_gun_touches()
            except FLAGGED as again:
                exc = again
                continue
            return None

    # -- the whole run -------------------------------------------------------------------------------
    def run(self) -> WizardResult:
        """Run the wizard to the end (saved, aborted or failed).

        Raises:
            WizardAborted: the operator pressed 'q' (nothing saved).
            WizardFailed: non-interactive and a step failed (nothing saved).
        """
        interactive = self.ui.interactive
        self.ui.say(f"Calibration wizard. The current file {self.out_path} is only replaced when you save.")
        while self.board_guess is None:
            try:
                self.locate_board()
            except BoardNotFound as exc:
                if not interactive:
                    raise WizardFailed(f"the board is not in view: {exc}") from exc
                self.ui.say(f"The board is not in view ({exc}). Jog the arm so the camera sees it all.", style="red")
                if self._choose("Enter retries, q aborts:", "q") == "q":
                    raise WizardAborted("aborted before calibrating") from None
        keys = f"1-{len(STEPS)}"
        step = 0
        while True:
            if step < len(STEPS):
                try:
                    self.run_step(step)
                except FLAGGED as exc:
                    self.ui.say(flagged_text(exc), style="red")
                    if not interactive:
                        raise WizardFailed(f"{STEPS[step]}: {exc}") from exc
                    elsewhere = self._redo_flagged(step, exc)
                    if elsewhere is not None:
                        step = elsewhere
                        continue
                except STEP_ERRORS as exc:
                    self.ui.say(f"Step {step + 1} ({STEPS[step]}) failed: {exc}", style="red")
                    if not interactive:
                        raise WizardFailed(f"{STEPS[step]}: {exc}") from exc
                    answer = self._choose(f"r redoes it, {keys} goes to a step, q aborts:", "rq")
                    step = self._after(answer, step, failed=True)
                    continue
                if not interactive:
                    step = self._next_step()
                    continue
                answer = self._choose(f"Enter: next step; r: redo {STEPS[step]}; {keys}: redo that step; q: abort:",
                                      "rq")
                step = self._after(answer, step)
                continue
            outcome, record = self._outcome()
            self.ui.say(_checks_text(record))
            if not _complete(record):  # a check failed or is missing: never saved
                if not interactive:
                    return WizardResult(None, outcome, self._metrics(outcome.metrics), passed=False, mat=self.mat,
                                        checks=record.checks)
                answer = self._choose(f"r redoes the mat validation, {keys} goes to a step, q aborts:", "rq")
                step = self._after(answer, len(STEPS) - 1, failed=True)
                continue
            if interactive:
                answer = self._choose(f"s saves to {self.out_path}; r redoes the mat validation; {keys} redo a "
                                      "step; q aborts without saving:", "srq")
                if answer == "":
                    self.ui.say("Type s to save, or q to abort without saving.")
                    continue
                if answer != "s":
                    step = self._after(answer, len(STEPS) - 1)
                    continue
            path = save_calibration(self.out_path, outcome.calibration, keep_previous=True)
            self.ui.say(f"Saved {path}.", style="green")
            return WizardResult(path, outcome, self._metrics(outcome.metrics), passed=True, mat=self.mat,
                                checks=record.checks)

    def _after(self, answer: str, step: int, failed: bool = False) -> int:
        if answer == "q":
            raise WizardAborted("aborted by the operator")
        if answer == "r" or (failed and answer == ""):
            return step
        if answer in STEP_KEYS:
            return int(answer) - 1
        return self._next_step()

    def _metrics(self, measured: dict[str, Any]) -> dict[str, Any]:
        """The measured metrics, with the evaluation's error figures added when there is an evaluation."""
        return measured if self.evaluate is None else self.evaluate(self.procedure, measured)

    def _outcome(self) -> tuple[CalibrationOutcome, ValidationRecord]:
        """The finished calibration with every check recorded (the procedure's and the mat's), passed or not."""
        outcome = self.procedure.result(allow_failed=True)
        checks = list(outcome.calibration.validation.checks if outcome.calibration.validation else ())
        if self.mat is not None:
            checks += mat_checks(self.mat, self.settings.limits)
        record = ValidationRecord(tuple(checks))
        metrics = dict(outcome.metrics)
        if self.mat is not None:
            metrics["validation_mat"] = self.mat.as_dict()
        metrics["checks"] = [c.to_json() for c in record.checks]
        local = None if self.mat is None or self.mat.correction is None else self.mat.correction.correction
        calibration = replace(outcome.calibration, validation=record, metrics=metrics, local_correction=local)
        return CalibrationOutcome(calibration, metrics), record


def mat_checks(mat: MatValidation, limits: GateLimits) -> list[CheckResult]:
    """The mat validation's gates: the probe check at the crossings from the job's stations (the chain
    that ties; with a fitted correction, its leave-one-out errors): its RMS, its lateral max and its 3D
    max; the correction's size (a large one means a step above went wrong); and the displacement test as
    a sanity check (a limit well above its noise; it cannot see an offset)."""
    d = mat.decisive
    checks = [CheckResult("mat.probe_rms_mm", d.rms_mm, limits.mat_probe_rms_mm, "mm"),
              CheckResult("mat.probe_xy_max_mm", d.xy_max_mm, limits.mat_probe_xy_max_mm, "mm"),
              CheckResult("mat.probe_max_mm", d.max_mm, limits.mat_probe_max_mm, "mm"),
              CheckResult("mat.displacement_max_mm", mat.displacement.max_inaccuracy_mm,
                          limits.mat_displacement_max_mm, "mm")]
    if mat.correction is not None:
        checks.append(CheckResult("mat.correction_mm", mat.correction.correction.magnitude_mm,
                                  limits.mat_correction_max_mm, "mm"))
    return checks


def _complete(record: ValidationRecord) -> bool:
    return record.passed and all(record.get(name) is not None for name in REQUIRED_CHECKS)


def _checks_text(record: ValidationRecord) -> str:
    lines = ["Checks:"] + [f"  {c.describe()}" for c in record.checks]
    missing = [name for name in REQUIRED_CHECKS if record.get(name) is None]
    if missing:
        lines.append("  missing: " + ", ".join(missing))
    lines.append("All checks passed." if _complete(record) else "NOT validated: nothing will be saved.")
    return "\n".join(lines)


def _touch_number(answer: str, total: int) -> int | None:
    """N from 't N' / 'tN' when 1 ≤ N ≤ total, else None."""
    text = answer.strip()
    if not text.startswith("t"):
        return None
    rest = text[1:].strip()
    if not rest.isdigit():
        return None
    n = int(rest)
    return n if 1 <= n <= total else None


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
