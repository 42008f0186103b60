"""What a part of a job needs before its runner starts: the open cell, the arm ready, a validated
calibration, the plan of placements and stations checked against the envelope, and the runner built over
them."""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rich.console import Console

from calibration.calibration_file import CellCalibration
from calibration.errors import CalibrationNotValidated
from calibration.gates import check_validated
from calibration.relocalization import RelocalizationLimits
from cell.acceptance import AcceptanceRules
from cell.background import Background, BackgroundRecorder
from cell.compose import job_calibration, open_cell
from cell.config import CellConfig
from cell.devices import CellDevices, TieInspector
from cell.guarded_arm import GuardedArm
from cell.job_plan import JobPlan, plan_job
from cell.job_record import open_job_record
from cell.journal import Journal
from cell.journal_records import TieState
from cell.live_view import ServeAddress
from cell.operator import ConsoleOperator, operator_for
from cell.person_base import PersonMovesBase
from cell.progress import RunProgress
from cell.recording import timeline_for
from cell.run_context import RunContext
from cell.runner import JobRunner, RunnerSettings
from cell.runner_ports import Operator
from drivers.depth_correction import corrected_camera
from drivers.errors import DeviceError, EmergencyStopError, ProtectiveStopError
from drivers.ports import ArmPort, Tool
from motion.envelope import SafetyEnvelope
from motion.height_map import HeightMap
from motion.move_cost import MoveProfile
from motion.path_reach import straight_moves_feasible
from motion.stations import FieldOfView
from motion.tie_motion import TieMotionParams
from motion.tie_planner import TiePathPlanner, TouchOff
from motion.tie_reach import TieReach
from motion.ur_kinematics import ur10e_reachable
from vision import detect_capture, prepare_camera
from vision.clearance import ClearanceParams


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
        settle_s=config.camera.settle_s, verify_ties=run.verify_ties)


def tie_planner(config: CellConfig) -> TiePathPlanner:
    m = config.motion
    return TiePathPlanner(
        TieMotionParams(approach_height_mm=m.approach_height_mm, travel_height_mm=m.travel_height_mm,
                        travel_speed_mm_s=m.travel_speed_mm_s, travel_accel_mm_s2=m.travel_accel_mm_s2,
                        descent_speed_mm_s=m.approach_speed_mm_s, descent_accel_mm_s2=m.approach_accel_mm_s2,
                        blend_mm=m.blend_mm, hop_lift_mm=m.hop_lift_mm, hop_clearance_mm=m.hop_clearance_mm),
        m.station_speed_mm_s, m.station_accel_mm_s2)


def _inspector(operator: object) -> TieInspector:
    """Who settles what the camera could not: the operator, if one is at the terminal; otherwise a resume
    with an unconfirmed tie must refuse rather than guess."""
    if isinstance(operator, ConsoleOperator):
        return operator
    return _RefuseToGuess()


class UnconfirmedTieError(DeviceError):
    """A tie was started and never confirmed, and nobody can look at the mat to settle it: the job stops
    (as a device fault does) rather than guess."""


class _RefuseToGuess:
    def has_wire(self, position_mm: np.ndarray, why: str) -> bool:
        where = ", ".join(f"{v:.0f}" for v in position_mm)
        raise UnconfirmedTieError("gun", f"the crossing at ({where}) mm: {why}, and no operator is at the "
                                         "terminal to look at it: resume from a terminal")


@dataclass(frozen=True)


class JobPart:
    runner: JobRunner
    devices: CellDevices
    plan: JobPlan
    calibration_note: str | None
    calibrating_s: float


def open_part(config: CellConfig, run_dir: Path, journal: Journal, rrd_path: Path, options: JobOptions,
               status: Console, stack: contextlib.ExitStack) -> JobPart:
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
        clock=devices.clock, inspector=_inspector(operator), operator=operator,
        evaluation=devices.evaluation, mat_top_z_mm=devices.site.mat_top_z_mm, tie_reach=tie_reach,
        height_map=HeightMap.covering(devices.site.mat_outline_base_mm), path_feasible=straight_moves_feasible)
    limits = RelocalizationLimits(prior_uncertainty_mm=config.base.move_uncertainty_mm,
                                  prior_uncertainty_deg=config.base.move_uncertainty_deg)
    return JobPart(JobRunner(context, limits), devices, plan, calibration_note, calibrating_s)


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
