"""``rebar-cell calibrate`` (the calibration wizard) and ``rebar-cell validate`` (its two validations alone).

``--sim`` runs against the simulated cell through the same device ports as the real one: a chessboard on
the mat area for ``calibrate``, the rebar mat for ``validate``, the sim operator hand-guiding the probe
(σ 0.3 mm). The sim cell starts from the deliberately perturbed calibration (~1 % focal, 3 mm and 1° of
hand-eye), and ``--json`` scores the result against the sim's truth. Without ``--sim`` the devices come
from the configuration (a UR arm and an OAK camera are required) and a person answers the prompts.

Exit codes: 0 saved / passed; 1 not saved, aborted, or validation failed; 2 bad input or a device error.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from calibration.calibration_file import (
    CalibrationError,
    CalibrationFileMissing,
    CellCalibration,
    check_matches_camera,
    load_calibration,
)
from calibration.validation import ValidationError
from cell.config import CellConfig, ConfigError, load_config
from cell.devices import arm_reach
from cell.wizard import CalibrationWizard, WizardFailed, WizardSettings
from cell.wizard_ports import ArmCameraPorts, ProbeOperator, WizardAborted
from cell.wizard_report import displacement_table, probe_text
from cell.wizard_ui import ConsoleUI, GuidedThenConfirmed, TerminalOperator
from cell.wizard_validate import MatValidation, MatValidationError, MatValidator
from drivers.errors import DeviceError, DevicesNotConnectedError
from drivers.ports import ArmPort, CameraPort


def add_calibrate_parser(sub: Any) -> argparse.ArgumentParser:
    p: argparse.ArgumentParser = sub.add_parser(
        "calibrate", help="calibration wizard: intrinsics, probe alignment, hand-eye, validation, save")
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
    p: argparse.ArgumentParser = sub.add_parser(
        "validate", help="check a calibration on the mat: displacement test and probe-touch check")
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
        if args.sim:
            return _calibrate_sim(args, ui)
        return _calibrate_real(args, ui)
    except (WizardAborted, KeyboardInterrupt) as exc:  # Ctrl-C too: teach mode is left, nothing is saved
        ui.say(f"Aborted ({exc or 'interrupted'}); {args.out} was not changed.", style="yellow")
        return 1
    except WizardFailed as exc:
        ui.say(f"Calibration failed: {exc}; {args.out} was not changed.", style="red")
        return 1
    except (ConfigError, CalibrationError, DevicesNotConnectedError, DeviceError, RealCellRefused) as exc:
        ui.say(f"error: {exc}", style="red")
        return 2


def _calibrate_sim(args: argparse.Namespace, ui: ConsoleUI) -> int:
    from mocks.sim_calibration_cell import build_sim_calibration_cell

    sim = build_sim_calibration_cell(args.seed)
    operator: ProbeOperator = sim.operator
    if ui.interactive:
        operator = GuidedThenConfirmed(sim.operator, TerminalOperator(ui))
    with sim.arm, sim.camera:
        ports = ArmCameraPorts(sim.arm, sim.camera, operator, sim.initial.T_flange_probe)
        wizard = CalibrationWizard(ports, ui, sim.initial, args.out, board=sim.board,
                                   settings=WizardSettings(reachable=sim.reachable), truth=sim.truth)
        result = wizard.run()
    metrics: dict[str, Any] = {**result.metrics, "saved": None if result.saved is None else str(result.saved),
                               "passed": result.passed}
    if result.saved is not None and result.outcome is not None:
        # The board is cleared away and the mat validation runs at the crossings, as the cell will tie them.
        ui.say("The board is taken away: validating the new calibration at the crossings of the mat.")
        on_mat = _validate_on_sim_mat(result.outcome.calibration, str(result.saved), args.seed, 2.0, ui,
                                      load_config(args.config))
        metrics["validation_board"] = metrics.get("validation")
        metrics["validation"] = on_mat.as_dict()
    _write_json(args.json, metrics)
    return 0 if result.saved is not None else 1


def _calibrate_real(args: argparse.Namespace, ui: ConsoleUI) -> int:
    config = load_config(args.config)
    initial_path = args.initial or (args.out if Path(args.out).exists() else None)
    if initial_path is None:
        raise RealCellRefused("the wizard plans its views from a starting calibration: pass --initial FILE "
                              "(a rough one will do, e.g. the camera's factory intrinsics and the CAD mounting)")
    initial = load_calibration(initial_path)
    with _real_devices(config) as (arm, camera):
        check_matches_camera(initial, camera.serial)
        ports = ArmCameraPorts(arm, camera, TerminalOperator(ui), initial.T_flange_probe)
        ui.say("Jog the arm so the camera sees the whole board from about 700 mm, clear of everything.")
        if ui.ask("Press Enter when it does (q aborts):") == "q":
            raise WizardAborted("aborted before calibrating")
        wizard = CalibrationWizard(ports, ui, initial, args.out, settings=WizardSettings(
            reachable=arm_reach(config).contains))
        result = wizard.run()
    _write_json(args.json, {**result.metrics, "saved": None if result.saved is None else str(result.saved),
                            "passed": result.passed})
    return 0 if result.saved is not None else 1


# -- validate ----------------------------------------------------------------------------------------
def run_validate(args: argparse.Namespace, input_fn: Callable[[str], str] | None = None,
                 console: Console | None = None) -> int:
    """The ``validate`` handler: 0 if the probe check passes, 1 if it fails, 2 on bad input."""
    console = console or Console()
    ui = ConsoleUI(console, input_fn, interactive=not args.sim)
    try:
        if args.sim:
            return _validate_sim(args, ui)
        return _validate_real(args, ui)
    except (WizardAborted, KeyboardInterrupt) as exc:
        ui.say(f"Aborted ({exc or 'interrupted'}).", style="yellow")
        return 1
    except (ConfigError, CalibrationError, DevicesNotConnectedError, DeviceError, RealCellRefused,
            MatValidationError, ValidationError) as exc:
        ui.say(f"error: {exc}", style="red")
        return 2


def _validate_sim(args: argparse.Namespace, ui: ConsoleUI) -> int:
    from mocks.rig import SimRig
    from mocks.sim_calibration import perturbed_calibration

    config = load_config(args.config)
    if args.calibration is not None:
        calibration, source = load_calibration(args.calibration), str(args.calibration)
    else:
        calibration, source = perturbed_calibration(SimRig()), "sim: deliberately perturbed calibration"
    result = _validate_on_sim_mat(calibration, source, args.seed, args.tolerance_mm, ui, config)
    _write_json(args.json, {"calibration": source, **result.as_dict()})
    return 0 if result.passed else 1


def _validate_on_sim_mat(calibration: CellCalibration, source: str, seed: int, tolerance_mm: float, ui: ConsoleUI,
                         config: CellConfig) -> MatValidation:
    """The two validations on the simulated mat, with a sim operator touching the true tie points."""
    from mocks.sim_cell import SimOptions, build_sim_cell
    from mocks.sim_operator import SimOperator

    options = SimOptions(mat_seed=config.sim.mat_seed, clutter_count=config.sim.clutter_count,
                         missing_bar_fraction=config.sim.missing_bar_fraction, artefacts=config.sim.artefacts,
                         render_seed=config.sim.render_seed + seed)
    with tempfile.TemporaryDirectory(prefix="rebar-validate-") as state_dir:
        sim = build_sim_cell(options, Path(state_dir))
        assert sim.arm is not None
        check_matches_camera(calibration, sim.camera.serial)
        operator = SimOperator(sim.arm, sim.rig.T_flange_probe, np.random.default_rng(seed + 2000),
                               tie_points_base_mm=sim.world.tie_points_base)
        with sim.arm, sim.camera:
            ports = ArmCameraPorts(sim.arm, sim.camera, operator, calibration.T_flange_probe)
            return _run_mat_validation(ports, calibration, source, tolerance_mm, ui, config)


def _validate_real(args: argparse.Namespace, ui: ConsoleUI) -> int:
    config = load_config(args.config)
    path = args.calibration or config.calibration.path
    if path is None:
        raise CalibrationFileMissing("validate needs a calibration: --calibration FILE or [calibration] path")
    calibration = load_calibration(path)
    with _real_devices(config) as (arm, camera):
        check_matches_camera(calibration, camera.serial)
        ports = ArmCameraPorts(arm, camera, TerminalOperator(ui), calibration.T_flange_probe)
        ui.say("Jog the arm so the camera looks down at the mat from about 700 mm, with room to move "
               "50 mm in +x and 60 mm in +y.")
        if ui.ask("Press Enter when it does (q aborts):") == "q":
            raise WizardAborted("aborted before validating")
        return _validate(ports, calibration, str(path), args, ui, config)


def _validate(ports: ArmCameraPorts, calibration: CellCalibration, source: str, args: argparse.Namespace,
              ui: ConsoleUI, config: CellConfig) -> int:
    result = _run_mat_validation(ports, calibration, source, args.tolerance_mm, ui, config)
    _write_json(args.json, {"calibration": source, **result.as_dict()})
    return 0 if result.passed else 1


def _run_mat_validation(ports: ArmCameraPorts, calibration: CellCalibration, source: str, tolerance_mm: float,
                        ui: ConsoleUI, config: CellConfig) -> MatValidation:
    ui.say(f"Validating {source} (camera {calibration.camera_serial}).")
    result = MatValidator(ports, calibration, method=config.vision.method, tolerance_mm=tolerance_mm).run()
    shift = ", ".join(f"{v:+.0f}" for v in result.shift_mm)
    ui.show(displacement_table(result.displacement,
                               f"Displacement test (the paper's Table 3): tool moved ({shift}) mm; a crossing "
                               "seen from the first camera pose moves the opposite way"))
    ui.say(probe_text(result.probe), style="green" if result.passed else "red")
    return result


# -- shared ------------------------------------------------------------------------------------------
class RealCellRefused(RuntimeError):
    """The configuration does not describe a real cell the wizard can drive (or lacks what it needs)."""


@contextlib.contextmanager
def _real_devices(config: CellConfig) -> Iterator[tuple[ArmPort, CameraPort]]:
    """The configured UR arm and OAK camera (and gun, opened with them), closed on exit.

    Raises:
        RealCellRefused: the arm is not a UR or the camera not an OAK.
        DevicesNotConnectedError: a device failed to connect.
    """
    if config.arm.kind != "ur":
        raise RealCellRefused(f"a real calibration needs a UR arm (arm.kind = 'ur'), the config has "
                              f"{config.arm.kind!r}; use --sim for the simulated cell")
    if config.camera.kind != "oak":
        raise RealCellRefused(f"a real calibration needs the real camera (camera.kind = 'oak'), the config has "
                              f"{config.camera.kind!r}; use --sim for the simulated cell")
    from cell.devices import open_devices

    with tempfile.TemporaryDirectory(prefix="rebar-calibrate-") as tmp, contextlib.ExitStack() as stack:
        devices = open_devices(config, Path(tmp), stack)
        yield devices.arm, devices.camera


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
