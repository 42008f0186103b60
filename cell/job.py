"""One tying job: the composed cell, its calibration and stations, the runner, and the summary.

The devices come from ``cell.compose``; this module sees only ports and plain data. It stores the job's
configuration in the run folder so that a resume carries on with exactly the same settings.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
import uuid
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from calibration.atomic_file import write_json_atomically
from calibration.calibration_file import CalibrationError, CellCalibration
from calibration.errors import CalibrationNotValidated
from calibration.gates import check_validated
from calibration.relocalization import RelocalizationLimits
from cell.acceptance import AcceptanceRules
from cell.background import Background, BackgroundRecorder
from cell.compose import job_calibration, open_cell, parse_config
from cell.config import CellConfig
from cell.devices import CellDevices, TieInspector
from cell.evaluation import EvaluationScore
from cell.guarded_arm import GuardedArm
from cell.job_plan import JobPlan, plan_job
from cell.job_record import finish_job_record, open_job_record
from cell.journal import JOURNAL_FILE, Journal, JournalDamaged, TieState
from cell.journal_chain import HEAD_FILE
from cell.live_view import ServeAddress
from cell.operator import ConsoleOperator, operator_for
from cell.person_base import PersonMovesBase
from cell.progress import RunProgress
from cell.recording import check_new_recording, timeline_for
from cell.run_context import RunContext
from cell.runner import MAX_TIE_ATTEMPTS, JobRunner, RunnerSettings
from cell.runner_ports import Operator
from cell.signals import terminate_on_signals
from cell.summary import JobSummary, print_summary, summarise, write_summary_json
from drivers.depth_correction import corrected_camera
from drivers.errors import ArmFault, DeviceError, DevicesNotConnectedError, EmergencyStopError, ProtectiveStopError
from drivers.ports import ArmPort, Tool
from motion.envelope import EnvelopeViolation, SafetyEnvelope
from motion.height_map import HeightMap
from motion.move_cost import MoveProfile
from motion.path_reach import straight_moves_feasible
from motion.placements import PlacementError
from motion.stations import FieldOfView, StationUnreachableError
from motion.tie_motion import TieMotionParams
from motion.tie_planner import TiePathPlanner, TouchOff
from motion.tie_reach import TieReach
from motion.ur_kinematics import ur10e_reachable
from vision import detect_capture, prepare_camera
from vision.clearance import ClearanceParams

RUN_FILE = "run.json"
"""The run folder's identity: the job id and the configuration the job started with."""
_SETUP_ERRORS = (DevicesNotConnectedError, CalibrationError, EnvelopeViolation, StationUnreachableError, ArmFault,
                 PlacementError)


class RunFolderError(RuntimeError):
    """The run folder can't be used: it exists for a new job, or lacks what a resume needs."""


class NothingToResume(RuntimeError):
    """The job in the run folder is finished: a resume would change nothing, so it does nothing."""


@dataclass(frozen=True)
class JobResult:
    summary: JobSummary
    run_dir: Path
    rrd_path: Path
    fault: str | None


def default_run_dir() -> Path:
    return Path("runs") / datetime.now(UTC).strftime("%Y%m%d-%H%M%S")


@dataclass(frozen=True)
class JobOptions:
    """How one part of a job is run, beside its configuration: ``status`` (default: the results' console)
    gets the progress, warnings and questions; ``operator`` defaults to the terminal's user, if any;
    ``serve`` streams the recording live; ``unlock_confirmed``: the operator confirmed a protective stop
    may be cleared; ``accept_unvalidated``: the operator accepts a calibration that did not pass its
    validation."""

    verbose: bool = False
    unlock_confirmed: bool = False
    operator: Operator | None = None
    status: Console | None = None
    serve: ServeAddress | None = None
    accept_unvalidated: bool = False


def start_job(config: CellConfig, run_dir: Path, *, rrd_path: Path | None, console: Console,
              verbose: bool = False, unlock_confirmed: bool = False, operator: Operator | None = None,
              status: Console | None = None, serve: ServeAddress | None = None,
              accept_unvalidated: bool = False) -> JobResult:
    """A new job in a new (or empty) run folder; ``console`` gets the results (the summary); the other
    keywords are ``JobOptions``.

    Raises:
        RunFolderError: the folder holds a run already, or is a file.
    """
    run_dir = Path(run_dir)
    _create_run_folder(run_dir, config)
    try:
        journal = Journal(run_dir, create=False, job_id=_job_id(run_dir))
        return _run(config, run_dir, journal, rrd_path or run_dir / "run.rrd", console,
                    JobOptions(verbose, unlock_confirmed, operator, status, serve, accept_unvalidated))
    except _SETUP_ERRORS:
        # Nothing was tied (the job failed while setting up): leave no half-made run folder behind.
        shutil.rmtree(run_dir, ignore_errors=True)
        raise


def _create_run_folder(run_dir: Path, config: CellConfig) -> None:
    """Make the run folder whole or not at all: its identity and its journal are written in a staging
    folder beside it, which is then renamed into place."""
    if run_dir.is_file():
        raise RunFolderError(f"{run_dir} is a file, not a run folder; pick another --run-dir")
    if run_dir.exists() and any(run_dir.iterdir()):
        raise RunFolderError(f"{run_dir} already holds a run; pick another --run-dir or use --resume {run_dir}")
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{run_dir.name}.", dir=run_dir.parent))
    try:
        job_id = str(uuid.uuid4())
        write_json_atomically(staging / RUN_FILE, {"job_id": job_id, "created_utc": datetime.now(UTC).isoformat(),
                                                   "config": config.model_dump(mode="json")})
        Journal(staging, create=True, job_id=job_id).close()
        if run_dir.exists():
            run_dir.rmdir()
        os.replace(staging, run_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def _read_run_file(run_dir: Path) -> dict[str, Any]:
    """Raises RunFolderError: the folder has no readable run file."""
    path = run_dir / RUN_FILE
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such run folder")
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or not isinstance(data.get("job_id"), str) or "config" not in data:
            raise ValueError("it lacks the job id or the configuration")
        return data
    except FileNotFoundError:
        raise RunFolderError(f"{run_dir}: no {RUN_FILE}; is this a run folder?") from None
    except ValueError as exc:
        raise RunFolderError(f"{path} is damaged ({exc}); the job can't be resumed from it") from None


def _job_id(run_dir: Path) -> str:
    return str(_read_run_file(run_dir)["job_id"])


def resume_job(run_dir: Path, *, rrd_path: Path | None, console: Console, verbose: bool = False,
               unlock_confirmed: bool = False, operator: Operator | None = None, status: Console | None = None,
               serve: ServeAddress | None = None, survey: bool = False,
               accept_unvalidated: bool = False) -> JobResult:
    """Continue an interrupted job with the configuration it started with. With ``survey``, its journal
    is set aside first (kept, not deleted) and the job goes on from a fresh one: the mat is surveyed again,
    and the crossings vision sees tied already are recorded tied, not tied again.

    Raises:
        RunFolderError: not a run folder, or its run file is damaged.
        NothingToResume: the job is finished (nothing was changed).
        JournalError: the journal is missing, or can't be trusted (then nothing is tied: guessing would
            risk tying twice).
    """
    run_dir = Path(run_dir)
    run = _read_run_file(run_dir)
    config = parse_config(run["config"], source=str(run_dir / RUN_FILE))
    status = status or console
    if survey:
        if config.base.kind != "fixed":
            raise RunFolderError("a job across several placements can't be surveyed again from here: the journal "
                                 "held where each placement stood. Put the base where the job started and start a "
                                 "new job: what vision sees tied already will not be tied again")
        kept = set_journal_aside(run_dir)
        status.print(f"the journal is set aside in {kept}; surveying the mat again", highlight=False)
    try:
        journal = Journal(run_dir, create=False, job_id=run["job_id"])
    except JournalDamaged as exc:
        raise JournalDamaged(f"{exc}. Nothing was tied. Survey the mat to rebuild the journal: "
                             f"rebar-cell run --resume {run_dir} --survey") from None
    if _finished(journal):
        journal.close()
        raise NothingToResume(f"the job in {run_dir} is finished: nothing to do, nothing was changed")
    next_part = int(journal.get_meta("parts") or 0) + 1
    return _run(config, run_dir, journal, rrd_path or run_dir / f"run.part{next_part}.rrd", console,
                JobOptions(verbose, unlock_confirmed, operator, status, serve, accept_unvalidated))


def set_journal_aside(run_dir: Path) -> Path:
    """Move a run folder's journal (and its head) aside and put a fresh, empty one for the same job in its
    place; returns where the old one now is. Nothing is deleted: the old journal stays for the post-mortem.

    Raises:
        RunFolderError: not a run folder, or its run file is damaged.
    """
    run_dir = Path(run_dir)
    job_id = _job_id(run_dir)
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    kept = run_dir / f"untrusted-{stamp}"
    kept.mkdir()
    for path in run_dir.iterdir():
        if path.name.startswith(JOURNAL_FILE) or path.name == HEAD_FILE:
            os.replace(path, kept / path.name)
    Journal(run_dir, create=True, job_id=job_id).close()
    return kept


def _finished(journal: Journal) -> bool:
    """Every placement done, no tie planned or unconfirmed, and no failed tie the runner would offer again."""
    placements = journal.placements()
    if not placements or any(state != "done" for state, _, _ in placements.values()):
        return False
    return not any(c.state in (TieState.PLANNED, TieState.STARTED)
                   or (c.state is TieState.FAILED and c.attempts < MAX_TIE_ATTEMPTS) for c in journal.crossings())


def check_arm_ready(arm: ArmPort, unlock_confirmed: bool) -> None:
    """Refuse to start on a stopped arm; unlock a protective stop only when the operator said so.

    Raises:
        EmergencyStopError: the e-stop is engaged (only a person at the cell can release it).
        ProtectiveStopError: the arm is protectively stopped and the operator has not confirmed an unlock.
    """
    status = arm.status()
    if status.emergency_stop:
        raise EmergencyStopError("arm", "the emergency stop is engaged: release it at the cell, then resume")
    if status.protective_stop:
        if not unlock_confirmed:
            raise ProtectiveStopError("arm", "the arm is in a protective stop: make the cell safe, then run again "
                                             "with --unlock-protective-stop")
        arm.unlock_protective_stop()


def runner_settings(config: CellConfig) -> RunnerSettings:
    """The runner's policy from the configuration: nothing of it defaults behind the config's back."""
    gun, run, motion = config.gun, config.run, config.motion
    return RunnerSettings(
        at_pose_tolerance_mm=motion.at_pose_tolerance_mm,
        acceptance=AcceptanceRules(edge_margin_px=config.stations.edge_margin_px, min_confidence=run.min_confidence,
                                   merge_radius_mm=run.merge_radius_mm),
        clearance=ClearanceParams(radius_mm=gun.clearance_radius_mm, max_height_mm=gun.clearance_height_mm),
        travel=MoveProfile(motion.travel_speed_mm_s, motion.travel_accel_mm_s2),
        touch_off=TouchOff(start_above_mm=motion.touch_off_start_mm, overtravel_mm=motion.touch_off_overtravel_mm,
                           speed_mm_s=motion.touch_off_speed_mm_s, drift_limit_mm=motion.contact_drift_limit_mm)
        if motion.touch_off else None,
        settle_s=config.camera.settle_s)


def tie_planner(config: CellConfig) -> TiePathPlanner:
    m = config.motion
    return TiePathPlanner(
        TieMotionParams(approach_height_mm=m.approach_height_mm, travel_height_mm=m.travel_height_mm,
                        travel_speed_mm_s=m.travel_speed_mm_s, travel_accel_mm_s2=m.travel_accel_mm_s2,
                        descent_speed_mm_s=m.approach_speed_mm_s, descent_accel_mm_s2=m.approach_accel_mm_s2,
                        blend_mm=m.blend_mm, hop_lift_mm=m.hop_lift_mm, hop_clearance_mm=m.hop_clearance_mm),
        m.station_speed_mm_s, m.station_accel_mm_s2)


def _run(config: CellConfig, run_dir: Path, journal: Journal, rrd_path: Path, console: Console,
         options: JobOptions) -> JobResult:
    wall_start = time.perf_counter()
    status = options.status or console
    check_new_recording(rrd_path)  # before anything of the job changes
    journal.set_meta("parts", int(journal.get_meta("parts") or 0) + 1)
    with contextlib.ExitStack() as stack:
        stack.callback(journal.close)
        part = _open_part(config, run_dir, journal, rrd_path, options, status, stack)
        runner, devices, plan = part.runner, part.devices, part.plan
        stations = plan.stations
        with terminate_on_signals():
            state = runner.run()
        wall = time.perf_counter() - wall_start - part.calibrating_s
        software = runner.stats.software_s + (wall - runner.stats.wall_s)
        totals = _accumulate(journal, software=software, detect=runner.stats.detect_s, plan=runner.stats.plan_s,
                             relocation=runner.stats.relocation_s, touch_off=runner.stats.touch_off_s,
                             motion_planned=runner.stats.motion_planned_s,
                             motion_measured=runner.stats.motion_measured_s, on_clock=runner.stats.charged_s, wall=wall)
        by_state = _accumulate_by_state(journal, runner.stats.job_time_by_state_s)
        job_time = devices.clock.now() if devices.clock.name == "sim" else totals["wall_s"]
        score = None
        if devices.evaluation is not None:
            devices.evaluation.note_time(devices.clock.now())
            skipped = np.array([c.position_mm for c in journal.crossings(state=TieState.SKIPPED)]).reshape(-1, 3)
            score = devices.evaluation.score(skipped)
        summary = summarise(state=state.value, stations=len(stations), placements=len(plan.placements),
                            relocation_time_s=totals["relocation_s"],
                            touch_off_time_s=totals["touch_off_s"], motion_planned_s=totals["motion_planned_s"],
                            motion_measured_s=totals["motion_measured_s"], time_by_state_s=by_state,
                            journal_counts=journal.counts(), score=score,
                            clock=devices.clock, job_time_s=job_time, software_time_s=totals["software_s"],
                            software_on_clock_s=totals["on_clock_s"],
                            detect_time_s=totals["detect_s"], plan_time_s=totals["plan_s"],
                            parts=int(journal.get_meta("parts")), failed_ties=_listed(journal, TieState.FAILED),
                            off_crossing_ties=_off_crossing_ties(journal, score),
                            skipped=_listed(journal, TieState.SKIPPED),
                            calibration_note=part.calibration_note)
    fault = None if runner.fault is None else f"{type(runner.fault).__name__}: {runner.fault}"
    print_summary(console, summary)
    write_summary_json(run_dir / "summary.json", summary)
    finish_job_record(run_dir)
    return JobResult(summary, run_dir, rrd_path, fault)


def _listed(journal: Journal, state: TieState) -> tuple[dict[str, Any], ...]:
    return tuple({"id": c.id, "position_mm": np.round(c.position_mm, 2).tolist(), "note": c.note}
                 for c in journal.crossings(state=state))


def _off_crossing_ties(journal: Journal, score: EvaluationScore | None) -> tuple[dict[str, Any], ...]:
    """The evaluation's off-crossing ties, each with the journal's crossing the cell meant to tie there."""
    if score is None or not score.off_crossing:
        return ()
    tied = journal.crossings(state=TieState.TIED)
    points = np.array([c.position_mm for c in tied]).reshape(-1, 3)
    out = []
    for tie in score.off_crossing:
        gaps = np.linalg.norm(points - tie.landed_mm, axis=1) if len(points) else np.zeros(0)
        meant = tied[int(np.argmin(gaps))].id if len(gaps) and float(gaps.min()) <= 25.0 else None
        out.append({"landed_mm": np.round(tie.landed_mm, 2).tolist(), "error_mm": tie.error_mm, "crossing_id": meant})
    return tuple(out)


def _inspector(operator: object) -> TieInspector:
    """On a real cell the inspector is the operator, if one is at the terminal; otherwise a resume with an
    unconfirmed tie must refuse rather than guess."""
    if isinstance(operator, ConsoleOperator):
        return operator
    return _RefuseToGuess()


class UnconfirmedTieError(DeviceError):
    """A tie was started and never confirmed, and nobody can look at the mat to settle it: the job stops
    (as a device fault does) rather than guess."""


class _RefuseToGuess:
    def has_wire(self, position_mm: np.ndarray) -> bool:
        where = ", ".join(f"{v:.0f}" for v in position_mm)
        raise UnconfirmedTieError("gun", f"a tie at ({where}) mm was started but never confirmed, and no "
                                              "operator is at the terminal to inspect it: resume from a terminal")


@dataclass(frozen=True)
class _Part:
    runner: JobRunner
    devices: CellDevices
    plan: JobPlan
    calibration_note: str | None
    calibrating_s: float


def _open_part(config: CellConfig, run_dir: Path, journal: Journal, rrd_path: Path, options: JobOptions,
               status: Console, stack: contextlib.ExitStack) -> _Part:
    """Open the cell, check the arm and the calibration, plan the job, and build its runner (all inside
    ``stack``)."""
    devices = open_cell(config, run_dir, stack)
    check_arm_ready(devices.arm, options.unlock_confirmed)
    started = time.perf_counter()
    calibration = job_calibration(config, devices)
    calibrating_s = time.perf_counter() - started  # a sim world's wizard, on a first run: not the job's time
    calibration_note = _validation_gate(calibration, options.accept_unvalidated, journal, status)
    camera = corrected_camera(devices.camera, calibration.depth_model, calibration.intrinsics)
    envelope = _envelope(devices)
    tie_reach = TieReach(calibration.T_flange_gun,
                         flange_reachable=lambda T: devices.reachable(T) and ur10e_reachable(T),
                         box_xy_mm=(envelope.box_min_mm[:2], envelope.box_max_mm[:2]),
                         carried_reach_mm=_sideways_reach_of_carried_points(calibration) + 5.0)
    plan = _plan_job(config, devices, calibration, tie_reach, envelope)
    recorder = open_job_record(stack, run_dir=run_dir, rrd_path=rrd_path, job_id=journal.job_id, devices=devices,
                               calibration=calibration, plan=plan, serve=options.serve, status=status)
    background = stack.enter_context(Background())  # closed (drained) before the recorder it writes to
    arm = GuardedArm(devices.arm, envelope, flange_points_mm=calibration.T_flange_camera[:3, 3][None, :])
    arm.select_tool(Tool.GUN, calibration.T_flange_gun)
    for station in plan.stations:  # refuse the whole plan up front rather than stop half-way through the mat
        arm.check_pose(station.T_base_flange @ calibration.T_flange_gun, f"station {station.index}")
    method = config.vision.method
    prepare_camera(calibration.intrinsics)  # the lens tables, once, not on the first station's clock
    progress = stack.enter_context(RunProgress(status, len(plan.placements), verbose=options.verbose,
                                               ties_before=journal.counts()[TieState.TIED.value]))
    operator = options.operator or operator_for(status, progress.paused)
    context = RunContext(
        camera=camera, arm=arm, gun=devices.gun, calibration=calibration, plan=plan, planner=tie_planner(config),
        base=devices.base or (PersonMovesBase(operator) if config.base.kind == "manual" else None),
        journal=journal, background=background, run_dir=run_dir, progress=progress,
        recorder=BackgroundRecorder(recorder, background, timeline_for(devices.clock).now),
        # Vision reports every crossing it sees; the runner's clearance check skips, with a reason, those
        # the gun's nose has no room for.
        detect=lambda capture: detect_capture(capture, method), settings=runner_settings(config),
        clock=devices.clock, inspector=devices.inspector or _inspector(operator), operator=operator,
        evaluation=devices.evaluation, mat_top_z_mm=devices.site.mat_top_z_mm, tie_reach=tie_reach,
        height_map=HeightMap.covering(devices.site.mat_outline_base_mm), path_feasible=straight_moves_feasible)
    limits = RelocalizationLimits(prior_uncertainty_mm=config.base.move_uncertainty_mm,
                                  prior_uncertainty_deg=config.base.move_uncertainty_deg)
    return _Part(JobRunner(context, limits), devices, plan, calibration_note, calibrating_s)


def _validation_gate(calibration: CellCalibration, accept_unvalidated: bool, journal: Journal,
                     status: Console) -> str | None:
    """Refuse a calibration that has not passed its validation, unless the operator accepts it for this
    part of the job; then say so, in the journal and in the summary. Returns that note (None: validated).

    Raises:
        CalibrationNotValidated: it has not, and the operator did not accept it.
    """
    try:
        check_validated(calibration)
    except CalibrationNotValidated as exc:
        if not accept_unvalidated:
            raise CalibrationNotValidated(f"{exc}; to run with it anyway, pass --accept-unvalidated-calibration",
                                          exc.check) from None
        note = f"run with an unvalidated calibration on the operator's word: {exc}"
        journal.set_meta("calibration_unvalidated", note)
        status.print(f"[yellow]warning:[/yellow] {note}", highlight=False)
        return note
    return None


def _accumulate_by_state(journal: Journal, part: dict[str, float]) -> dict[str, float]:
    """Add this part's job time by state to the job's, kept in the journal."""
    totals: dict[str, float] = journal.get_meta("time_by_state") or {}
    totals = {k: round(float(totals.get(k, 0.0)) + part.get(k, 0.0), 4) for k in sorted({*totals, *part})}
    journal.set_meta("time_by_state", totals)
    return totals


def _accumulate(journal: Journal, **seconds: float) -> dict[str, float]:
    """Add this part's times (``software``, ``detect``, ``plan``, ``relocation``, ``wall``; s) to the job's
    totals, kept in the journal so a resume reports the whole job.

    A part killed before it ends adds no times (they were never written): the totals cover the parts that
    finished, while ``parts`` counts every part that started.
    """
    totals: dict[str, float] = journal.get_meta("totals") or {}
    totals = {f"{name}_s": float(totals.get(f"{name}_s", 0.0)) + value for name, value in seconds.items()}
    journal.set_meta("totals", totals)
    return totals


def _plan_job(config: CellConfig, devices: CellDevices, calibration: CellCalibration, tie_reach: TieReach,
              envelope: SafetyEnvelope) -> JobPlan:
    """The base's placements and their stations; the first placement is where the base stands now."""
    intr = calibration.intrinsics
    fov = FieldOfView.from_intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    start = devices.arm.flange_pose()[:2, 3]
    return plan_job(devices.site.mat_outline_base_mm, devices.site.mat_top_z_mm, config.base, config.stations, fov,
                    calibration.T_flange_camera, tie_reach, devices.reachable, start)


def _sideways_reach_of_carried_points(calibration: CellCalibration) -> float:
    """How far the camera stands out sideways from the gun's TCP (mm): at some yaw, that far beyond a tie."""
    camera_in_tcp = np.linalg.inv(calibration.T_flange_gun) @ np.append(calibration.T_flange_camera[:3, 3], 1.0)
    flange_in_tcp = np.linalg.inv(calibration.T_flange_gun)[:3, 3]
    return float(max(np.hypot(*camera_in_tcp[:2]), np.hypot(*flange_in_tcp[:2])))


def _envelope(devices: CellDevices) -> SafetyEnvelope:
    e = devices.site.envelope
    return SafetyEnvelope(e.box_min_mm, e.box_max_mm, devices.site.mat_top_z_mm, e.min_height_above_mat_mm)
