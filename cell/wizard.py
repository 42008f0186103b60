"""The calibration wizard: guided steps over ``calibration.procedure``, on the cell's device ports.

Steps: 0. locate the board (one frame from where the arm is, PnP with the starting calibration);
1. intrinsics (views planned from that guess; coverage and per-view errors as they come in);
2. probe alignment (freedrive touches of board corners; live leave-one-out residuals);
3. hand-eye; 4. validation (displacement test and hold-out probe check); then save.

Interactively, after each step the operator presses Enter to go on, 'r' to redo it, a step number to
redo that step, or 'q' to abort; at the end 's' saves atomically (``save_calibration``). Aborting, or
a failed validation, never touches the existing file. Non-interactively (``--sim``) the steps run in
order, each once, and the file is saved only if the validation passes.

Frames: base, flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardSpec
from calibration.calibration_file import CellCalibration, save_calibration
from calibration.coverage import Coverage
from calibration.detection import BoardNotFound, ChessboardDetector
from calibration.frame_alignment import FrameAlignment, FrameAlignmentError, align_touches
from calibration.hand_eye import HandEyeError, solve_board_pose
from calibration.intrinsics import IntrinsicsError
from calibration.procedure import (
    CalibrationOutcome,
    CalibrationProcedure,
    ProcedureError,
    ValidationFailed,
    default_touch_corners,
    holdout_corners,
)
from calibration.transforms import Matrix4
from calibration.validation import ValidationError
from calibration.view_planning import ViewSpec, hand_eye_views, intrinsics_views, plan_flange_poses
from cell.wizard_ports import ArmCameraPorts, TouchRequest, WizardAborted
from cell.wizard_report import (
    alignment_text,
    coverage_text,
    displacement_table,
    hand_eye_text,
    intrinsics_text,
    probe_text,
    touch_text,
)
from cell.wizard_ui import ConsoleUI
from drivers.errors import DeviceError
from vision.capture import CameraIntrinsics

STEPS = ("intrinsics", "probe alignment", "hand-eye", "validation")
# What a failing step raises: shown to the operator, who may redo the step (or aborts, in --sim).
STEP_ERRORS = (ProcedureError, IntrinsicsError, HandEyeError, FrameAlignmentError, ValidationError, BoardNotFound,
               DeviceError)


class WizardFailed(RuntimeError):
    """A step failed with nobody to redo it (non-interactive mode); nothing was saved."""


@dataclass(frozen=True)
class WizardSettings:
    """How the wizard plans: the farthest view distance (mm), the arm's reach check on flange poses,
    the validation view distance (mm), the number of alignment touches (a 5x5 grid by default)."""

    max_distance_mm: float = 950.0
    validation_distance_mm: float = 700.0
    touch_grid: tuple[int, int] = (5, 5)
    reachable: Callable[[Matrix4], bool] | None = None


@dataclass(frozen=True)
class WizardResult:
    """What the wizard ended with: the saved path (None if nothing was saved), the outcome (None if the
    steps did not all complete), and the metrics (with a simulator's error figures when one scored them)."""

    saved: Path | None
    outcome: CalibrationOutcome | None
    metrics: dict[str, Any]
    passed: bool


class CalibrationWizard:
    """Drives ``CalibrationProcedure`` through ``ArmCameraPorts`` with a terminal UI.

    ``initial`` is the calibration the cell starts from (the current file, or the sim's perturbed one):
    its intrinsics and hand-eye plan the views, its probe and gun offsets are kept. ``evaluate`` (from a
    simulator's evaluation only) adds error figures against its truth to the reported metrics; the saved
    file never holds them.
    """

    def __init__(self, ports: ArmCameraPorts, ui: ConsoleUI, initial: CellCalibration, out_path: Path, *,
                 board: BoardSpec | None = None, settings: WizardSettings | None = None,
                 evaluate: Callable[[CalibrationProcedure, dict[str, Any]], dict[str, Any]] | None = None) -> None:
        self.ports = ports
        self.ui = ui
        self.initial = initial
        self.out_path = Path(out_path)
        self.board = board or BoardSpec()
        self.settings = settings or WizardSettings()
        self.evaluate = evaluate
        self.procedure = CalibrationProcedure(ports, self.board, initial.T_flange_probe, initial.T_flange_gun,
                                              on_view=self._on_view)
        self.board_guess: Matrix4 | None = None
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

    def _plan(self, views: Sequence[ViewSpec]) -> list[Matrix4]:
        poses = plan_flange_poses(self.board, self._B(), self._X(), self._K(), views,
                                  max_distance_mm=self.settings.max_distance_mm, reachable=self.settings.reachable)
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
        touches, the vision chain's miss at that point."""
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
        """Run (or redo) one step and show its figures."""
        p = self.procedure
        self.ui.say(f"\n== Step {step + 1}/4: {STEPS[step]} ==", style="bold cyan")
        if step == 0:
            poses = self._plan(intrinsics_views(self._K()))
            self._planned = len(poses)
            self.ui.say(f"Capturing {len(poses)} views that sweep the board over the whole image.")
            self.ui.say(intrinsics_text(p.run_intrinsics(poses)))
        elif step == 1:
            corners = default_touch_corners(self.board, *self.settings.touch_grid)
            self.ui.say(f"Probe alignment: {len(corners)} touches. The arm goes into freedrive for each; "
                        "bring the probe tip to the named corner and press Enter.")
            self._touch_board, self._touch_base, self._touch_mode = [], [], "align"
            self.ports.start_series(len(corners))
            self.ui.say(alignment_text(p.run_frame_alignment(corners, T_base_board_guess=self._B())))
        elif step == 2:
            before = self._X()
            poses = self._plan(hand_eye_views())
            self.ui.say(f"Capturing {len(poses)} hand-eye views (plus the intrinsic views).")
            self.ui.say(hand_eye_text(p.run_hand_eye(poses), before))
        else:
            view = self._plan([ViewSpec(self.settings.validation_distance_mm)])[0]
            holdouts = holdout_corners(self.board, p.touched_corners)
            self.ui.say(f"Validation: displacement test, then {len(holdouts)} hold-out probe touches.")
            self.ports.start_series(len(holdouts))
            self._touch_mode = "holdout"
            displacement, probe = p.run_validation(view, holdouts=holdouts)
            self.ui.show(displacement_table(displacement, "Displacement test (the paper's Table 3), board centre"))
            self.ui.say(probe_text(probe), style="green" if probe.passed else "red")

    def _done(self, step: int) -> bool:
        p = self.procedure
        return (p.intrinsics, p.frame_alignment, p.hand_eye, p.probe)[step] is not None

    def _next_step(self) -> int:
        return next((i for i in range(len(STEPS)) if not self._done(i)), len(STEPS))

    def _choose(self, prompt: str, allowed: str) -> str:
        """Ask until the answer is '' (go on), one of ``allowed``, or a step number 1-4."""
        while True:
            answer = self.ui.ask(prompt)
            if answer in ("", *allowed) or answer in ("1", "2", "3", "4"):
                return answer
            self.ui.say(f"'{answer}' is not an option.")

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
        step = 0
        while True:
            if step < len(STEPS):
                try:
                    self.run_step(step)
                except STEP_ERRORS as exc:
                    self.ui.say(f"Step {step + 1} ({STEPS[step]}) failed: {exc}", style="red")
                    if not interactive:
                        raise WizardFailed(f"{STEPS[step]}: {exc}") from exc
                    answer = self._choose("r redoes it, 1-4 goes to a step, q aborts:", "rq")
                    step = self._after(answer, step, failed=True)
                    continue
                if not interactive:
                    step = self._next_step()
                    continue
                answer = self._choose(f"Enter: next step; r: redo {STEPS[step]}; 1-4: redo that step; q: abort:", "rq")
                step = self._after(answer, step)
                continue
            outcome = self._outcome()
            if outcome is None:  # the validation failed: never saved
                if not interactive:
                    return WizardResult(None, None, self._metrics(self.procedure.metrics()), passed=False)
                answer = self._choose("r redoes the validation, 1-4 goes to a step, q aborts:", "rq")
                step = self._after(answer, len(STEPS) - 1, failed=True)
                continue
            if interactive:
                answer = self._choose(f"s saves to {self.out_path}; r redoes the validation; 1-4 redo a step; "
                                      "q aborts without saving:", "srq")
                if answer == "":
                    self.ui.say("Type s to save, or q to abort without saving.")
                    continue
                if answer != "s":
                    step = self._after(answer, len(STEPS) - 1)
                    continue
            path = save_calibration(self.out_path, outcome.calibration)
            self.ui.say(f"Saved {path}.", style="green")
            return WizardResult(path, outcome, self._metrics(outcome.metrics), passed=True)

    def _after(self, answer: str, step: int, failed: bool = False) -> int:
        if answer == "q":
            raise WizardAborted("aborted by the operator")
        if answer == "r" or (failed and answer == ""):
            return step
        if answer in ("1", "2", "3", "4"):
            return int(answer) - 1
        return self._next_step()

    def _metrics(self, measured: dict[str, Any]) -> dict[str, Any]:
        """The measured metrics, with the evaluation's error figures added when there is an evaluation."""
        return measured if self.evaluate is None else self.evaluate(self.procedure, measured)

    def _outcome(self) -> CalibrationOutcome | None:
        """The finished calibration, or None (said why) when the probe check failed."""
        try:
            return self.procedure.result()
        except ValidationFailed as exc:
            self.ui.say(f"Not saving: {exc}", style="red")
            return None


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
