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

Each step's work is ``cell.wizard_steps``' (``WizardSteps``, which ``CalibrationWizard`` builds on), the
gates beyond the procedure's ``cell.wizard_checks``'; this module runs the steps with the operator.

Frames: base, flange, OpenCV camera, board; mm.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from calibration.calibration_file import save_calibration
from calibration.depth_model import DepthCalibrationError
from calibration.detection import BoardNotFound
from calibration.frame_alignment import FrameAlignmentError, TouchesFlagged
from calibration.gates import CheckResult, ValidationRecord
from calibration.hand_eye import HandEyeError
from calibration.intrinsics import IntrinsicsError
from calibration.local_correction import LocalCorrectionError
from calibration.procedure import CalibrationOutcome, ProcedureError
from calibration.tool_tcp import TcpCalibrationError, TcpTouchFlagged
from calibration.validation import ValidationError
from cell.wizard_checks import checks_text, complete, mat_checks
from cell.wizard_ports import WizardAborted
from cell.wizard_report import alignment_text, flagged_text, gun_tcp_text
from cell.wizard_steps import STEPS, MatValidate, WizardSettings, WizardSteps
from cell.wizard_validate import MatValidation, MatValidationError
from drivers.errors import DeviceError
from motion.stations import StationUnreachableError

STEP_KEYS = tuple(str(i) for i in range(1, len(STEPS) + 1))
# What a failing step raises: shown to the operator, who may redo the step (or aborts, in --sim).
STEP_ERRORS = (ProcedureError, IntrinsicsError, HandEyeError, FrameAlignmentError, ValidationError, BoardNotFound,
               DepthCalibrationError, TcpCalibrationError, MatValidationError, LocalCorrectionError,
               StationUnreachableError, DeviceError)
FLAGGED = (TouchesFlagged, TcpTouchFlagged)


class WizardFailed(RuntimeError):
    """A step failed with nobody to redo it (non-interactive mode); nothing was saved."""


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


class CalibrationWizard(WizardSteps):
    """Drives ``CalibrationProcedure`` through ``ArmCameraPorts`` with a terminal UI.

    ``initial`` is the calibration the cell starts from (the current file, or the sim's drawings): its
    intrinsics and hand-eye plan the views, its probe offset is kept and its gun offset is where the gun
    TCP step starts from. ``evaluate`` (from a simulator's evaluation only) adds error figures against
    its truth to the reported metrics; the saved file never holds them. ``validate_on_mat`` runs the mat
    validation for a calibration (None: the step cannot run, and nothing is saved).
    """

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
            self.ui.say(checks_text(record))
            if not complete(record):  # a check failed or is missing: never saved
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


__all__ = ["FLAGGED", "STEPS", "STEP_ERRORS", "STEP_KEYS", "CalibrationWizard", "MatValidate", "WizardFailed",
           "WizardResult", "WizardSettings", "mat_checks"]
