"""``rebar-cell run``: tie a mat (the simulated one with no config), or resume an interrupted job."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console

from calibration.calibration_file import CalibrationError
from cell.config import ConfigError, load_config
from cell.job import RunFolderError, default_run_dir, resume_job, start_job
from cell.journal import JournalError
from cell.summary import write_summary_json
from drivers.errors import ArmFault, DevicesNotConnectedError
from motion.envelope import EnvelopeViolation
from motion.stations import StationUnreachableError


def add_run_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser("run", help="run a tying job (the simulated cell by default)")
    p.add_argument("--config", type=Path, help="cell configuration (TOML); default: the simulated cell")
    p.add_argument("--run-dir", type=Path, help="run folder (default runs/<timestamp>)")
    p.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue the interrupted job in RUN_DIR")
    p.add_argument("--summary-json", type=Path, help="also write the job summary here")
    p.add_argument("--rrd", type=Path, help="rerun recording path (default in the run folder)")
    p.add_argument("--arm", choices=["sim", "ur"], help="override the config's arm kind")
    p.add_argument("--arm-host", help="UR controller address, e.g. 127.0.0.2 (implies --arm ur)")
    p.add_argument("--calibration", type=Path, help="override the config's calibration file")
    p.add_argument("--sim-calibration", choices=["true", "perturbed"],
                   help="the simulated cell's starting calibration when no file is given")
    p.add_argument("--unlock-protective-stop", action="store_true",
                   help="the operator confirms the cell is safe: clear the arm's protective stop before starting")
    p.add_argument("-v", "--verbose", action="store_true", help="log every transition and tie")
    p.set_defaults(handler=run_run)
    return p


def run_run(args: argparse.Namespace) -> int:
    console = Console(stderr=False)
    try:
        if args.resume is not None:
            if args.config or args.run_dir:
                console.print("[red]--resume continues a job with its own config and folder; "
                              "drop --config/--run-dir[/red]")
                return 2
            result = resume_job(args.resume, rrd_path=args.rrd, console=console, verbose=args.verbose,
                                unlock_confirmed=args.unlock_protective_stop)
        else:
            config = _with_overrides(load_config(args.config), args)
            run_dir = args.run_dir or default_run_dir()
            console.print(f"run folder: {run_dir}")
            result = start_job(config, run_dir, rrd_path=args.rrd, console=console, verbose=args.verbose,
                               unlock_confirmed=args.unlock_protective_stop)
    except (ConfigError, RunFolderError, JournalError, CalibrationError, DevicesNotConnectedError,
            EnvelopeViolation, StationUnreachableError, ArmFault) as exc:
        console.print(f"[red]error:[/red] {exc}", soft_wrap=True)
        return 2
    if args.summary_json is not None:
        write_summary_json(args.summary_json, result.summary)
    console.print(f"recording: {result.rrd_path}  (open with: rerun {result.rrd_path})")
    return 0 if result.fault is None and result.summary.state == "done" else 1


def _with_overrides(config: Any, args: argparse.Namespace) -> Any:
    arm: dict[str, Any] = {}
    if args.arm:
        arm["kind"] = args.arm
    if args.arm_host:
        arm.update(kind="ur", host=args.arm_host)
    updates: dict[str, Any] = {}
    if arm:
        updates["arm"] = config.arm.model_copy(update=arm)
    if args.calibration:
        updates["calibration"] = config.calibration.model_copy(update={"path": args.calibration})
    if args.sim_calibration:
        updates["sim"] = config.sim.model_copy(update={"calibration": args.sim_calibration})
    return config.model_copy(update=updates) if updates else config
