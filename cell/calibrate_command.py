"""``rebar-cell calibrate`` (the calibration wizard) and ``rebar-cell validate`` (its two validations alone).

``--sim`` runs against the simulated cell through the same device ports as the real one: a chessboard and
a touch-off mark on the mat area for ``calibrate``, then the rebar mat for its mat validation and for
``validate``, the sim operator hand-guiding the probe (σ 0.3 mm) and the gun. The world is the one
``--config``'s ``[sim]`` section describes (``errors``, ``error_seed``, the mat), the same a job with that
configuration runs in. The sim cell starts from what an uncalibrated cell believes (factory intrinsics,
the drawings), and ``--json`` scores the result against the sim's truth. Without ``--sim`` the devices
come from the configuration (a UR arm and an OAK camera are required) and a person answers the prompts.

``calibrate`` saves only a calibration that passed every check, the mat validation included; the file it
replaces is kept beside it (``<name>.<n>``). Exit codes: 0 saved / passed; 1 not saved (a check failed,
aborted); 2 bad input or a device error.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rich.console import Console

from calibration.calibration_file import (
    CalibrationError,
    CalibrationFileMissing,
    CellCalibration,
    check_matches_camera,
    load_calibration,
)
from calibration.local_correction import LocalCorrectionError
from calibration.validation import ValidationError
from cell.compose import RealCellRefused, load_config, sim_validation_calibration, validation_cell, wizard_cell
from cell.config import CellConfig, ConfigError
from cell.wizard import CalibrationWizard, MatValidate, WizardFailed, WizardSettings
from cell.wizard_ports import ArmCameraPorts, ProbeOperator, WizardAborted
from cell.wizard_report import correction_text, displacement_table, probe_text
from cell.wizard_ui import ConsoleUI, GuidedThenConfirmed, TerminalOperator
from cell.wizard_validate import MatValidation, MatValidationError, MatValidator
from drivers.depth_correction import corrected_camera
from drivers.errors import DeviceError, DevicesNotConnectedError
from drivers.ports import ArmPort, CameraPort
from motion.stations import FieldOfView, Station, StationUnreachableError, plan_stations
from vision.clearance import ClearanceParams


def add_calibrate_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser("calibrate")
    p.add_argument("--sim", action="store_true",
                   help="run the whole wizard against the simulated cell (non-interactive unless --interactive)")
    p.add_argument("--interactive", action="store_true", help="with --sim: ask at every step as on a real cell")
    p.add_argument("--out", type=Path, default=Path("calibration.json"),
                   help="calibration file to write (default calibration.json); replaced only on save")
    p.add_argument("--initial", type=Path,
                   help="starting calibration (real cell; default: the --out file if it exists)")
    p.add_argument("--json", type=Path, metavar="METRICS_OUT", help="write the metrics (sim: scored vs truth)")
    p.add_argument("--config", type=Path, help="cell configuration (TOML)")
    p.add_argument("--seed", type=int, default=0, help="sim noise seed")
    p.set_defaults(handler=run_calibrate)
    return p


def add_validate_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser("validate")
    p.add_argument("--sim", action="store_true", help="validate on the simulated cell (non-interactive)")
    p.add_argument("--calibration", type=Path,
                   help="calibration file (sim default: the deliberately perturbed calibration)")
    p.add_argument("--json", type=Path, metavar="OUT", help="write the results as JSON")
    p.add_argument("--tolerance-mm", type=float, default=2.0, help="probe check pass limit (max 3D error, mm)")
    p.add_argument("--config", type=Path, help="cell configuration (TOML)")
    p.add_argument("--seed", type=int, default=0, help="sim noise seed")
    p.set_defaults(handler=run_validate)
    return p


# -- calibrate ---------------------------------------------------------------------------------------
def run_calibrate(args: argparse.Namespace, input_fn: Callable[[str], str] | None = None,
                  console: Console | None = None) -> int:
    """The ``calibrate`` handler (``input_fn``/``console`` let tests script the terminal)."""
    console = console or Console()
    interactive = bool(getattr(args, "interactive", False)) or not args.sim
    ui = ConsoleUI(console, input_fn, interactive=interactive)
    try:
        return _calibrate(args, ui)
    except (WizardAborted, KeyboardInterrupt) as exc:  # Ctrl-C too: teach mode is left, nothing is saved
        ui.say(f"Aborted ({exc or 'interrupted'}); {args.out} was not changed.", style="yellow")
        return 1
    except WizardFailed as exc:
        ui.say(f"Calibration failed: {exc}; {args.out} was not changed.", style="red")
        return 1
    except (ConfigError, CalibrationError, DevicesNotConnectedError, DeviceError, RealCellRefused) as exc:
        ui.say(f"error: {exc}", style="red")
        return 2


def _calibrate(args: argparse.Namespace, ui: ConsoleUI) -> int:
    config = load_config(args.config)
    initial_path = args.initial or (args.out if Path(args.out).exists() else None)
    return calibrate_cell(config, ui, sim=args.sim, seed=args.seed, out=Path(args.out), initial_path=initial_path,
                          json_path=args.json)


def calibrate_sim_world(config: CellConfig, out: Path, seed: int = 0) -> bool:
    """Run the whole wizard, unattended, on the simulated world ``config`` describes; True if it saved a
    validated calibration to ``out`` (its steps are not shown)."""
    ui = ConsoleUI(Console(quiet=True), None, interactive=False)
    return calibrate_cell(config, ui, sim=True, seed=seed, out=out, initial_path=None, json_path=None) == 0


def calibrate_cell(config: CellConfig, ui: ConsoleUI, *, sim: bool, seed: int, out: Path,
                   initial_path: Path | None, json_path: Path | None) -> int:
    """The wizard's steps, then the save (only if every check passed) and the metrics: 0 saved, 1 not."""
    with wizard_cell(config, sim=sim, seed=seed, initial_path=initial_path,
                     operator=TerminalOperator(ui)) as cell:
        operator: ProbeOperator = cell.operator
        if cell.simulated and ui.interactive:
            operator = GuidedThenConfirmed(cell.operator, TerminalOperator(ui))
        ports = ArmCameraPorts(cell.arm, cell.camera, operator, cell.initial.T_flange_probe)
        if not cell.simulated:
            ui.say("Jog the arm so the camera sees the whole board from about 700 mm, clear of everything.")
            if ui.ask("Press Enter when it does (q aborts):") == "q":
                raise WizardAborted("aborted before calibrating")
        settings = WizardSettings(reachable=cell.reachable)
        tolerance = settings.limits.mat_probe_max_mm
        on_mat: MatValidate
        if cell.simulated:
            def on_mat(calibration: CellCalibration) -> MatValidation:
                # The board is cleared away: the same world's mat, as the cell will tie it.
                ui.say("The board is taken away: validating the new calibration at the crossings of the mat.")
                return _validate_on_mat(calibration, "the new calibration", tolerance, ui, config, sim=True,
                                        seed=seed, fit_correction=True)
        else:
            if config.mat is None:
                raise RealCellRefused("the mat validation looks from the job's stations: the configuration needs [mat]")
            outline, top = np.asarray(config.mat.outline_base_mm, float), float(config.mat.top_z_mm)

            def on_mat(calibration: CellCalibration) -> MatValidation:
                ui.say("Take the board away and clear the mat. Press Enter when the arm may move over it.")
                if ui.ask("Press Enter when it may (q aborts):") == "q":
                    raise WizardAborted("aborted before the mat validation")
                return _run_mat_validator(calibration, cell.arm, cell.camera, operator, tolerance, ui, config,
                                          outline, top, cell.reachable, fit_correction=True)
        wizard = CalibrationWizard(ports, ui, cell.initial, out, board=cell.board, settings=settings,
                                   evaluate=cell.evaluate, validate_on_mat=on_mat)
        result = wizard.run()
    metrics: dict[str, Any] = {**result.metrics, "saved": None if result.saved is None else str(result.saved),
                               "passed": result.passed}
    metrics.pop("validation_mat", None)
    metrics["validation_board"] = metrics.get("validation")
    metrics["validation"] = None if result.mat is None else result.mat.as_dict()
    metrics["checks"] = [c.to_json() for c in result.checks]
    if result.saved is None:
        failed = [c.name for c in result.checks if not c.passed]
        ui.say(f"Not saved ({'failed: ' + ', '.join(failed) if failed else 'a required check is missing'}); "
               f"{out} was not changed.", style="red")
    _write_json(json_path, metrics)
    return 0 if result.saved is not None else 1


# -- validate ----------------------------------------------------------------------------------------
def run_validate(args: argparse.Namespace, input_fn: Callable[[str], str] | None = None,
                 console: Console | None = None) -> int:
    """The ``validate`` handler: 0 if the probe check passes, 1 if it fails, 2 on bad input."""
    console = console or Console()
    ui = ConsoleUI(console, input_fn, interactive=not args.sim)
    try:
        config = load_config(args.config)
        calibration, source = _calibration_to_validate(args, config)
        result = _validate_on_mat(calibration, source, args.tolerance_mm, ui, config, sim=args.sim, seed=args.seed)
    except (WizardAborted, KeyboardInterrupt) as exc:
        ui.say(f"Aborted ({exc or 'interrupted'}).", style="yellow")
        return 1
    except (ConfigError, CalibrationError, DevicesNotConnectedError, DeviceError, RealCellRefused,
            MatValidationError, ValidationError, LocalCorrectionError, StationUnreachableError) as exc:
        ui.say(f"error: {exc}", style="red")
        return 2
    _write_json(args.json, {"calibration": source, **result.as_dict()})
    return 0 if result.passed else 1


def _calibration_to_validate(args: argparse.Namespace, config: CellConfig) -> tuple[CellCalibration, str]:
    path = args.calibration or config.calibration.path
    if path is not None:
        return load_calibration(path), str(path)
    if args.sim:
        return sim_validation_calibration()
    raise CalibrationFileMissing("validate needs a calibration: --calibration FILE or [calibration] path")


def _validate_on_mat(calibration: CellCalibration, source: str, tolerance_mm: float, ui: ConsoleUI,
                     config: CellConfig, *, sim: bool, seed: int, fit_correction: bool = False) -> MatValidation:
    """The validations at the mat's crossings, from the job's stations: the displacement test and the
    probe-touch check (with ``fit_correction``, the local correction fitted and judged by leave-one-out)."""
    with validation_cell(config, sim=sim, seed=seed, operator=TerminalOperator(ui)) as cell:
        if not sim:
            ui.say("Clear the mat: the arm will visit the job's camera stations over it.")
            if ui.ask("Press Enter when it may (q aborts):") == "q":
                raise WizardAborted("aborted before validating")
        ui.say(f"Validating {source} (camera {calibration.camera_serial}).")
        return _run_mat_validator(calibration, cell.arm, cell.camera, cell.operator, tolerance_mm, ui, config,
                                  cell.site.mat_outline_base_mm, cell.site.mat_top_z_mm, cell.reachable,
                                  fit_correction=fit_correction)


def validation_stations(calibration: CellCalibration, config: CellConfig, outline_base_mm: NDArray[np.float64],
                        mat_top_z_mm: float, reachable: Callable[[NDArray[np.float64]], bool],
                        start_xy_mm: NDArray[np.float64]) -> tuple[Station, ...]:
    """The job's camera stations for this calibration: the validation looks from where the job will look,
    so the arm's pose-dependent errors it measures are the job's.

    Raises:
        ValueError, StationUnreachableError: the stations cannot be planned (as for a job).
    """
    intr = calibration.intrinsics
    fov = FieldOfView.from_intrinsics(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    stations = plan_stations(outline_base_mm, fov, config.stations.camera_height_mm, mat_top_z_mm,
                             calibration.T_flange_camera, border_margin_mm=config.stations.border_margin_mm,
                             crossing_margin_mm=config.stations.crossing_margin_mm, reachable=reachable,
                             start_xy_mm=start_xy_mm)
    return stations


def _run_mat_validator(calibration: CellCalibration, arm: ArmPort, camera: CameraPort, operator: ProbeOperator,
                       tolerance_mm: float, ui: ConsoleUI, config: CellConfig, outline_base_mm: NDArray[np.float64],
                       mat_top_z_mm: float, reachable: Callable[[NDArray[np.float64]], bool], *,
                       fit_correction: bool) -> MatValidation:
    """The mat checks from the job's stations, with the camera's depth corrected by ``calibration`` as the
    job will correct it, and their tables printed.

    Raises:
        CalibrationMismatch: the calibration was made for another camera.
        MatValidationError, ValidationError, LocalCorrectionError, WizardAborted, DeviceError: see
            ``MatValidator.run``.
    """
    check_matches_camera(calibration, camera.serial)
    seen = corrected_camera(camera, calibration.depth_model, calibration.intrinsics)
    ports = ArmCameraPorts(arm, seen, operator, calibration.T_flange_probe)
    stations = validation_stations(calibration, config, np.asarray(outline_base_mm, float), mat_top_z_mm, reachable,
                                   np.asarray(arm.flange_pose(), float)[:2, 3])
    ui.say(f"Looking from the job's {len(stations)} camera stations; a few crossings are touched from each.")
    clearance = ClearanceParams(radius_mm=config.gun.clearance_radius_mm, max_height_mm=config.gun.clearance_height_mm)
    result = MatValidator(ports, calibration, method=config.vision.method, tolerance_mm=tolerance_mm,
                          stations=stations, fit_correction=fit_correction, clearance=clearance).run()
    shift = ", ".join(f"{v:+.0f}" for v in result.shift_mm)
    ui.show(displacement_table(result.displacement,
                               f"Displacement test (the paper's Table 3): tool moved ({shift}) mm; a crossing "
                               "seen from the first camera pose moves the opposite way"))
    if result.probe_corrected is not None and result.correction is not None:
        ui.say("as seen: " + probe_text(result.probe))
        ui.say(correction_text(result.correction))
        ui.say("corrected, each touch held out: " + probe_text(result.probe_corrected),
               style="green" if result.passed else "red")
    else:
        ui.say(probe_text(result.probe), style="green" if result.passed else "red")
    return result


# -- shared ------------------------------------------------------------------------------------------
def _write_json(path: Path | None, data: dict[str, Any]) -> None:
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=1, default=_jsonable) + "\n")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")
