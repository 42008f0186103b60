"""``rebar-cell run``: tie a mat (the simulated one with no config), or resume an interrupted job.

stdout carries the results (the summary, where the run folder, the recording and the report are);
stderr the progress, warnings, the operator's questions and errors, so ``rebar-cell run > result.txt``
keeps a clean result and still shows the job on the terminal.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from rich.console import Console

from calibration.calibration_file import CalibrationError
from cell.compose import load_config, parse_config
from cell.config import CellConfig, ConfigError
from cell.job import JobResult, resume_job, start_job
from cell.journal import JournalError
from cell.live_view import DEFAULT_PORT, LiveViewError, ServeAddress, parse_serve
from cell.recording import RecordingExistsError
from cell.report import REPORT_FILE
from cell.report_data import SUMMARY_FILE
from cell.run_folder import NothingToResume, RunFolderError, default_run_dir
from cell.summary import JobSummary, write_summary_json
from drivers.errors import ArmFault, DevicesNotConnectedError
from motion.envelope import EnvelopeViolation
from motion.stations import StationUnreachableError

EXIT_OK, EXIT_SHORT, EXIT_USAGE = 0, 1, 2
_SETUP_ERRORS = (ConfigError, RunFolderError, JournalError, CalibrationError, DevicesNotConnectedError,
                 EnvelopeViolation, StationUnreachableError, ArmFault, RecordingExistsError, LiveViewError)


def add_run_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "run",
        description="Tie every crossing of a mat once, station by station, or resume an interrupted job. "
                    "Exit 0 when the job is done and every crossing found was tied once or reported skipped "
                    "with its reason; 1 when it stopped or fell short; 2 for bad input or a device that did "
                    "not start.")
    p.add_argument("--config", type=Path, metavar="FILE", help="cell configuration (TOML); default: the simulated cell")
    p.add_argument("--run-dir", type=Path, metavar="DIR", help="run folder (default runs/<UTC timestamp>)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue the interrupted job in RUN_DIR")
    p.add_argument("--survey", action="store_true",
                   help="with --resume, when the journal can't be trusted: set it aside and start a fresh one for "
                        "the same job; the mat is surveyed again and what vision sees already tied is not tied "
                        "again")
    p.add_argument("--summary-json", type=Path, metavar="PATH", help="also write the job summary here")
    p.add_argument("--rrd", type=Path, metavar="PATH",
                   help="rerun recording path (default: run.rrd in the run folder, run.partN.rrd on a resume); "
                        "never overwritten")
    p.add_argument("--serve", nargs="?", const="", default=None, metavar="[HOST:]PORT",
                   help=f"stream the recording live: rerun's web viewer on PORT (default {DEFAULT_PORT}), its "
                        "gRPC server on PORT+1; loopback unless HOST names an interface (e.g. 0.0.0.0)")
    p.add_argument("--arm", choices=["sim", "ur"], help="override the config's arm kind")
    p.add_argument("--arm-host", metavar="ADDRESS",
                   help="UR controller address, e.g. 127.0.0.2 (implies --arm ur)")
    p.add_argument("--calibration", type=Path, metavar="FILE", help="override the config's calibration file")
    p.add_argument("--sim-calibration", choices=["wizard", "true", "perturbed"],
                   help="the simulated cell's calibration when no file is given: the wizard's (the default), or "
                        "an oracle's (unvalidated: it needs --accept-unvalidated-calibration)")
    p.add_argument("--accept-unvalidated-calibration", action="store_true",
                   help="run with a calibration that has not passed its validation (the summary says so)")
    p.add_argument("--unlock-protective-stop", action="store_true",
                   help="the operator confirms the cell is safe: clear the arm's protective stop before starting")
    p.add_argument("-v", "--verbose", action="store_true", help="log every transition and tie")
    p.set_defaults(handler=run_run)
    return p


def run_run(args: argparse.Namespace) -> int:
    """Exit 0 when the job is done and every crossing it found was tied once (or reported skipped with its
    reason); 1 when the job stopped or fell short; 2 on bad input or a device that failed to start."""
    out = Console(soft_wrap=True)
    err = Console(stderr=True, soft_wrap=True)
    if args.survey and args.resume is None:
        err.print("[red]error:[/red] --survey goes with --resume RUN_DIR (a new job surveys the mat anyway)")
        return EXIT_USAGE
    try:
        serve = None if args.serve is None else parse_serve(args.serve)
        if args.rrd is not None and args.rrd.exists():
            raise RecordingExistsError(f"--rrd {args.rrd} exists; a recording is never overwritten")
        result = _resume(args, out, err, serve) if args.resume is not None else _start(args, out, err, serve)
    except NothingToResume as exc:
        out.print(f"nothing to do: {exc}", highlight=False)
        return _finished_job_exit(args.resume, err)
    except _SETUP_ERRORS as exc:
        err.print(f"[red]error:[/red] {_one_line(exc)}", highlight=False)
        return EXIT_USAGE
    if args.summary_json is not None:
        write_summary_json(args.summary_json, result.summary)
    _print_where(out, result)
    if result.fault is not None:
        err.print(f"[red]the job stopped:[/red] {_one_line(result.fault)}", highlight=False)
    for reason in result.summary.shortfalls():
        err.print(f"[red]not a success:[/red] {reason}", highlight=False)
    if result.summary.state != "done":
        err.print(f"resume it with: rebar-cell run --resume {result.run_dir}", highlight=False)
    return EXIT_OK if result.fault is None and not result.summary.shortfalls() else EXIT_SHORT


def _finished_job_exit(run_dir: Path, err: Console) -> int:
    """A finished job's exit code again: 1 while its summary says it fell short (a resume that finds nothing
    to do doesn't turn a job with ties off their crossing into a success), else 0."""
    try:
        summary = JobSummary.from_json(json.loads((run_dir / SUMMARY_FILE).read_text()))
    except (OSError, ValueError) as exc:
        err.print(f"[red]not a success:[/red] the finished job's summary can't be read ({_one_line(str(exc))})",
                  highlight=False)
        return EXIT_SHORT
    shortfalls = summary.shortfalls()
    for reason in shortfalls:
        err.print(f"[red]not a success:[/red] {reason}", highlight=False)
    return EXIT_SHORT if shortfalls else EXIT_OK


def _start(args: argparse.Namespace, out: Console, err: Console, serve: ServeAddress | None) -> JobResult:
    config = _with_overrides(load_config(args.config), args)
    run_dir = args.run_dir or default_run_dir()
    err.print(f"run folder: {run_dir}", highlight=False)
    return start_job(config, run_dir, rrd_path=args.rrd, console=out, status=err, verbose=args.verbose,
                     unlock_confirmed=args.unlock_protective_stop, serve=serve,
                     accept_unvalidated=args.accept_unvalidated_calibration)


def _resume(args: argparse.Namespace, out: Console, err: Console, serve: ServeAddress | None) -> JobResult:
    overrides = [flag for flag, given in (("--config", args.config), ("--run-dir", args.run_dir), ("--arm", args.arm),
                                          ("--arm-host", args.arm_host), ("--calibration", args.calibration),
                                          ("--sim-calibration", args.sim_calibration)) if given]
    if overrides:
        raise RunFolderError(f"--resume continues a job with its own configuration and folder; drop "
                             f"{', '.join(overrides)}")
    return resume_job(args.resume, rrd_path=args.rrd, console=out, status=err, verbose=args.verbose,
                      unlock_confirmed=args.unlock_protective_stop, serve=serve, survey=args.survey,
                      accept_unvalidated=args.accept_unvalidated_calibration)


def _print_where(out: Console, result: JobResult) -> None:
    parts = sorted(result.run_dir.glob("run*.rrd"), key=lambda p: (len(p.name), p.name))
    if result.rrd_path not in parts:
        parts.append(result.rrd_path)
    out.print(f"run folder: {result.run_dir}", highlight=False)
    out.print(f"report: {result.run_dir / REPORT_FILE}", highlight=False)
    out.print(f"recording: {result.rrd_path}", highlight=False)
    out.print(f"open it with: {rerun_command()} {' '.join(str(p) for p in parts)}", highlight=False)


def rerun_command() -> str:
    """The rerun viewer that came with this installation, as the operator can type it from here (the
    README's set-up puts it in the repository's .venv, which is not on PATH)."""
    viewer = Path(sys.executable).parent / "rerun"
    if not viewer.exists():
        return f"{sys.executable} -m rerun_cli"
    try:
        relative = os.path.relpath(viewer)
    except ValueError:  # another drive (Windows)
        return str(viewer)
    return relative if not relative.startswith("..") else str(viewer)


def _one_line(exc: BaseException | str) -> str:
    return " ".join(str(exc).split())


def _with_overrides(config: CellConfig, args: argparse.Namespace) -> CellConfig:
    """The configuration with the command line's overrides, validated again as a whole (a UR arm, say,
    brings its own keys and needs the site described)."""
    data = config.model_dump(mode="json")
    if args.arm:
        data["arm"] = {"kind": args.arm} if args.arm != data["arm"]["kind"] else data["arm"]
    if args.arm_host:
        data["arm"] = {**(data["arm"] if data["arm"]["kind"] == "ur" else {}), "kind": "ur", "host": args.arm_host}
    if args.calibration:
        data["calibration"]["path"] = str(args.calibration)
    if args.sim_calibration:
        if data.get("sim") is None:
            raise ConfigError("--sim-calibration applies to the simulated cell only")
        data["sim"]["calibration"] = args.sim_calibration
    return parse_config(data, source="configuration with command-line overrides")
