"""One tying job, started or resumed: a part of it runs (``cell.job_setup`` builds it), then its times
add to the job's and the summary is written.

The devices come from ``cell.compose``; this module sees only ports and plain data. The job's
configuration is stored in its run folder (``cell.run_folder``) so that a resume carries on with exactly
the same settings.
"""

from __future__ import annotations

import contextlib
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from calibration.calibration_file import CalibrationError
from cell.compose import parse_config
from cell.config import CellConfig
from cell.evaluation import EvaluationScore
from cell.job_record import finish_job_record
from cell.job_setup import JobOptions, open_part
from cell.journal import Journal, JournalDamaged
from cell.journal_records import TieState
from cell.live_view import ServeAddress
from cell.recording import check_new_recording
from cell.report_data import SUMMARY_FILE
from cell.run_folder import (
    RUN_FILE,
    NothingToResume,
    RunFolderError,
    create_run_folder,
    job_finished,
    job_id_of,
    read_run_file,
    set_journal_aside,
)
from cell.runner_ports import Operator
from cell.signals import terminate_on_signals
from cell.summary import JobSummary, print_summary, summarise, write_summary_json
from drivers.errors import ArmFault, DevicesNotConnectedError
from motion.envelope import EnvelopeViolation
from motion.placements import PlacementError
from motion.stations import StationUnreachableError

_SETUP_ERRORS = (DevicesNotConnectedError, CalibrationError, EnvelopeViolation, StationUnreachableError, ArmFault,
                 PlacementError)


@dataclass(frozen=True)


class JobResult:
    summary: JobSummary
    run_dir: Path
    rrd_path: Path
    fault: str | None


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
    create_run_folder(run_dir, config)
    try:
        journal = Journal(run_dir, create=False, job_id=job_id_of(run_dir))
        return _run(config, run_dir, journal, rrd_path or run_dir / "run.rrd", console,
                    JobOptions(verbose, unlock_confirmed, operator, status, serve, accept_unvalidated))
    except _SETUP_ERRORS:
        # Nothing was tied (the job failed while setting up): leave no half-made run folder behind.
        shutil.rmtree(run_dir, ignore_errors=True)
        raise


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
    run = read_run_file(run_dir)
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
    if job_finished(journal):
        journal.close()
        raise NothingToResume(f"the job in {run_dir} is finished: nothing to do, nothing was changed")
    next_part = int(journal.get_meta("parts") or 0) + 1
    return _run(config, run_dir, journal, rrd_path or run_dir / f"run.part{next_part}.rrd", console,
                JobOptions(verbose, unlock_confirmed, operator, status, serve, accept_unvalidated))


def _run(config: CellConfig, run_dir: Path, journal: Journal, rrd_path: Path, console: Console,
         options: JobOptions) -> JobResult:
    wall_start = time.perf_counter()
    status = options.status or console
    check_new_recording(rrd_path)  # before anything of the job changes
    journal.set_meta("parts", int(journal.get_meta("parts") or 0) + 1)
    with contextlib.ExitStack() as stack:
        stack.callback(journal.close)
        part = open_part(config, run_dir, journal, rrd_path, options, status, stack)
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
    write_summary_json(run_dir / SUMMARY_FILE, summary)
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


