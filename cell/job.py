"""One tying job, composed from the configuration: devices, calibration, stations, runner, summary.

This is the only place that knows which concrete devices are in use. It opens them with an ExitStack so
they close in reverse order, and it stores the job's configuration in the run folder so that a resume
carries on with exactly the same settings.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from calibration.calibration_file import CalibrationError, CellCalibration
from cell.calibration_source import resolve_calibration
from cell.config import CellConfig, parse_config
from cell.detection import detect_for_cell
from cell.devices import CellDevices, open_devices
from cell.guarded_arm import GuardedArm
from cell.journal import Journal
from cell.operator import ConsoleOperator, operator_for
from cell.progress import RunProgress
from cell.recording import RunRecorder
from cell.runner import JobRunner, Operator, RunnerSettings, TieInspector
from cell.summary import JobSummary, print_summary, summarise, write_summary_json
from cell.tie_planner import TiePathPlanner
from drivers.errors import ArmFault, DevicesNotConnectedError, EmergencyStopError, ProtectiveStopError
from drivers.ports import ArmPort, Tool
from motion.envelope import EnvelopeViolation, SafetyEnvelope
from motion.stations import FieldOfView, Station, StationUnreachableError, plan_stations
from motion.tie_motion import TieMotionParams
from vision import prepare_camera
from vision.scoring import TRUTH_FILE

CONFIG_SNAPSHOT = "config.json"
_SETUP_ERRORS = (DevicesNotConnectedError, CalibrationError, EnvelopeViolation, StationUnreachableError, ArmFault)


class RunFolderError(RuntimeError):
    """The run folder can't be used: it exists for a new job, or lacks what a resume needs."""


@dataclass(frozen=True)
class JobResult:
    summary: JobSummary
    run_dir: Path
    rrd_path: Path
    fault: str | None


def default_run_dir() -> Path:
    return Path("runs") / datetime.now(UTC).strftime("%Y%m%d-%H%M%S")


def start_job(config: CellConfig, run_dir: Path, *, rrd_path: Path | None, console: Console,
              verbose: bool = False, unlock_confirmed: bool = False, operator: Operator | None = None) -> JobResult:
    """A new job in a new (or empty) run folder. ``operator`` defaults to the terminal's user, if any."""
    run_dir = Path(run_dir)
    if run_dir.exists() and any(run_dir.iterdir()):
        raise RunFolderError(f"{run_dir} already holds a run; pick another --run-dir or use --resume {run_dir}")
    created = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    try:
        (run_dir / CONFIG_SNAPSHOT).write_text(json.dumps(config.model_dump(mode="json"), indent=1))
        journal = Journal(run_dir, create=True)
        return _run(config, run_dir, journal, rrd_path or run_dir / "run.rrd", console, verbose, unlock_confirmed,
                    operator)
    except _SETUP_ERRORS:
        # Nothing was tied (the job failed while setting up): leave no half-made run folder behind.
        if created:
            shutil.rmtree(run_dir, ignore_errors=True)
        else:
            for child in run_dir.iterdir():
                shutil.rmtree(child) if child.is_dir() else child.unlink()
        raise


def resume_job(run_dir: Path, *, rrd_path: Path | None, console: Console, verbose: bool = False,
               unlock_confirmed: bool = False, operator: Operator | None = None) -> JobResult:
    """Continue an interrupted job with the configuration it started with."""
    run_dir = Path(run_dir)
    snapshot = run_dir / CONFIG_SNAPSHOT
    if not snapshot.is_file():
        raise RunFolderError(f"{run_dir}: no {CONFIG_SNAPSHOT}; is this a run folder?")
    config = parse_config(json.loads(snapshot.read_text()), source=str(snapshot))
    journal = Journal(run_dir, create=False)
    next_part = int(journal.get_meta("parts") or 0) + 1
    return _run(config, run_dir, journal, rrd_path or run_dir / f"run.part{next_part}.rrd", console, verbose,
                unlock_confirmed, operator)


def _check_arm_ready(arm: ArmPort, unlock_confirmed: bool) -> None:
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


def _run(config: CellConfig, run_dir: Path, journal: Journal, rrd_path: Path, console: Console,
         verbose: bool, unlock_confirmed: bool = False, operator: Operator | None = None) -> JobResult:
    wall_start = time.perf_counter()
    journal.set_meta("parts", int(journal.get_meta("parts") or 0) + 1)
    with contextlib.ExitStack() as stack:
        stack.callback(journal.close)
        devices = open_devices(config, run_dir, stack)
        _check_arm_ready(devices.arm, unlock_confirmed)
        calibration = resolve_calibration(config, devices)
        stations = _plan_stations(config, devices, calibration)
        recorder = stack.enter_context(RunRecorder(rrd_path, recording_id=_recording_id(journal)))
        if devices.sim is not None:
            recorder.truth(devices.sim.world.tie_points_base)
        arm = GuardedArm(devices.arm, _envelope(config, devices),
                         flange_points_mm=calibration.T_flange_camera[:3, 3][None, :])
        arm.select_tool(Tool.GUN, calibration.T_flange_gun)
        for station in stations:  # refuse the whole plan up front rather than stop half-way through the mat
            arm.check_pose(station.T_base_flange @ calibration.T_flange_gun, f"station {station.index}")
        m = config.motion
        planner = TiePathPlanner(
            TieMotionParams(approach_height_mm=m.approach_height_mm, travel_height_mm=m.travel_height_mm,
                            travel_speed_mm_s=m.travel_speed_mm_s, travel_accel_mm_s2=m.travel_accel_mm_s2,
                            descent_speed_mm_s=m.approach_speed_mm_s, descent_accel_mm_s2=m.approach_accel_mm_s2,
                            blend_mm=m.blend_mm),
            m.station_speed_mm_s, m.station_accel_mm_s2)
        method = config.vision.method
        prepare_camera(calibration.intrinsics)  # the lens tables, once, not on the first station's clock
        progress = stack.enter_context(RunProgress(console, len(stations), verbose=verbose))
        operator = operator or operator_for(console)
        settings = RunnerSettings(at_pose_tolerance_mm=m.at_pose_tolerance_mm,
                                  merge_radius_mm=config.run.merge_radius_mm,
                                  min_confidence=config.run.min_confidence,
                                  edge_margin_px=config.stations.edge_margin_px)
        runner = JobRunner(
            camera=devices.camera, arm=arm, gun=devices.gun, calibration=calibration, stations=stations,
            planner=planner, journal=journal, recorder=recorder, run_dir=run_dir, progress=progress,
            # The detector drops crossings within the runner's own clearance: one radius for both.
            detect=lambda capture: detect_for_cell(capture, method, settings.clearance), settings=settings,
            clock=devices.clock, inspector=devices.inspector or _inspector(operator), operator=operator,
            tie_error=devices.last_tie_error,
            capture_sidecars=_truth_sidecar(devices),
        )
        state = runner.run()
        wall = time.perf_counter() - wall_start
        software = runner.stats.software_s + (wall - runner.stats.wall_s)
        totals = _accumulate(journal, software, runner.stats.detect_s, runner.stats.plan_s)
        if devices.sim is not None:
            devices.sim.world.note_time(devices.clock())
        counts = journal.counts()
        summary = summarise(
            state=state.value, stations=len(stations), journal_counts=counts,
            crossings_found=sum(counts.values()),
            score=devices.sim.world.score() if devices.sim is not None else None,
            sim_time_s=devices.clock(), software_time_s=totals["software_s"], detect_time_s=totals["detect_s"],
            plan_time_s=totals["plan_s"], parts=int(totals["parts"]))
    fault = None if runner.fault is None else f"{type(runner.fault).__name__}: {runner.fault}"
    print_summary(console, summary)
    if fault:
        console.print(f"[red]The job stopped: {fault}[/red]\nResume it with: rebar-cell run --resume {run_dir}")
    write_summary_json(run_dir / "summary.json", summary)
    return JobResult(summary, run_dir, rrd_path, fault)


def _truth_sidecar(devices: CellDevices) -> Callable[[], dict[str, Any]] | None:
    sim = devices.sim
    if sim is None or sim.camera is not devices.camera:
        return None
    return lambda: {TRUTH_FILE: sim.camera.last_truth} if sim.camera.last_truth is not None else {}


def _inspector(operator: object) -> TieInspector:
    """On a real cell the inspector is the operator, if one is at the terminal; otherwise a resume with an
    unconfirmed tie must refuse rather than guess."""
    if isinstance(operator, ConsoleOperator):
        return operator
    return _RefuseToGuess()


class _RefuseToGuess:
    def has_wire(self, position_mm: np.ndarray) -> bool:
        where = ", ".join(f"{v:.0f}" for v in position_mm)
        raise RuntimeError(f"a tie at ({where}) mm was started but never confirmed, and no operator is at the "
                           "terminal to inspect it: resume from a terminal")


def _accumulate(journal: Journal, software_s: float, detect_s: float, plan_s: float) -> dict[str, float]:
    """Add this part's times to the job's totals, kept in the journal so a resume reports the whole job.

    A part killed before it ends adds no times (they were never written): the totals cover the parts that
    finished, while ``parts`` counts every part that started.
    """
    totals = journal.get_meta("totals") or {"software_s": 0.0, "detect_s": 0.0, "plan_s": 0.0}
    totals = {"software_s": totals["software_s"] + software_s, "detect_s": totals["detect_s"] + detect_s,
              "plan_s": totals["plan_s"] + plan_s}
    journal.set_meta("totals", totals)
    return {**totals, "parts": int(journal.get_meta("parts"))}


def _recording_id(journal: Journal) -> str:
    job_id = journal.get_meta("job_id")
    if job_id is None:
        job_id = str(uuid.uuid4())
        journal.set_meta("job_id", job_id)
    return str(job_id)


def _mat_outline_and_top(config: CellConfig, devices: CellDevices) -> tuple[np.ndarray, float]:
    if config.mat.outline_base_mm is not None and config.mat.top_z_mm is not None:
        return np.asarray(config.mat.outline_base_mm, dtype=float), float(config.mat.top_z_mm)
    if devices.sim is None:
        raise ValueError("a real cell needs [mat] outline_base_mm and top_z_mm in its configuration")
    return devices.sim.mat_outline_base_mm(), devices.sim.mat_top_z_mm()


def _plan_stations(config: CellConfig, devices: CellDevices, calibration: CellCalibration) -> tuple[Station, ...]:
    outline, top_z = _mat_outline_and_top(config, devices)
    intr = calibration.intrinsics
    fov = FieldOfView.from_intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    start = devices.arm.flange_pose()[:2, 3]
    return plan_stations(outline, fov, config.stations.camera_height_mm, top_z, calibration.T_flange_camera,
                         border_margin_mm=config.stations.border_margin_mm,
                         crossing_margin_mm=config.stations.crossing_margin_mm,
                         reachable=devices.reachable, start_xy_mm=start)


def _envelope(config: CellConfig, devices: CellDevices) -> SafetyEnvelope:
    _, top_z = _mat_outline_and_top(config, devices)
    e = config.envelope
    return SafetyEnvelope(e.box_min_mm, e.box_max_mm, top_z, e.min_height_above_mat_mm)
