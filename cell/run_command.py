"""``rebar-cell run``: tie a mat (the simulated one with no config), or resume an interrupted job."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console

from calibration.calibration_file import CalibrationError
from cell.compose import load_config, parse_config
from cell.config import CellConfig, ConfigError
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
    """Exit 0 when the job is done and every crossing it found was tied once (or reported skipped with its
    reason); 1 when the job stopped or fell short; 2 on bad input or a device that failed to start."""
    console = Console(stderr=False)
    errors = Console(stderr=True)
    try:
        if args.resume is not None:
            if args.config or args.run_dir:
                errors.print("[red]error:[/red] --resume continues a job with its own config and folder; "
                             "drop --config/--run-dir")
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
        errors.print(f"[red]error:[/red] {exc}", soft_wrap=True)
        return 2
    if args.summary_json is not None:
        write_summary_json(args.summary_json, result.summary)
    console.print(f"recording: {result.rrd_path}  (open with: rerun {result.rrd_path})")
    shortfalls = result.summary.shortfalls()
    for reason in shortfalls:
        errors.print(f"[red]not a success:[/red] {reason}", soft_wrap=True)
    return 0 if result.fault is None and not shortfalls else 1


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
