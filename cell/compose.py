"""The composition root: the one module of the cell that knows the simulator.

It builds the registry of device kinds (the real ones and the simulator's plug-in), and from a
configuration it builds what a command needs: the open devices of a job with their clock, site and
(simulator only) evaluation port; the calibration a job starts from; the cells the calibration wizard
and the validation drive. Everything else in ``cell/`` sees ports and plain data.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.board import BoardSpec
from calibration.calibration_file import (
    CalibrationError,
    CalibrationFileMissing,
    CellCalibration,
    check_matches_camera,
    check_staleness,
    load_calibration,
)
from calibration.procedure import CalibrationProcedure
from calibration.transforms import apply
from cell.config import CellConfig, EnvelopeConfig
from cell.device_kinds import arm_reach, register_real_kinds
from cell.devices import CellDevices, JobClock, Site, TieInspector
from cell.evaluation import EvaluationScore, TieEvaluation
from cell.registry import BuildContext, DeviceRegistry, Role
from cell.wizard import WizardFailed
from drivers.errors import DeviceError, DevicesNotConnectedError
from drivers.ports import ArmPort, CameraPort
from mocks.cell_plugin import (
    SIM_ARMS,
    SIM_CAMERAS,
    SIM_ENVELOPE_MAX_MM,
    SIM_ENVELOPE_MIN_MM,
    SIM_GUNS,
    SimPlugin,
    SimWorldSettings,
)
from vision.scoring import TRUTH_FILE

_SIM = "sim"  # the key of the simulator's world in a BuildContext's ``shared``


def _sim_world(context: BuildContext) -> SimPlugin:
    """The job's one simulated world, built on first use, on whatever arm the cell has."""
    plugin = context.shared.get(_SIM)
    if plugin is None:
        settings = context.config.sim
        assert isinstance(settings, SimWorldSettings)
        external = None if isinstance(context.config.arm, SIM_ARMS) else context.arm
        plugin = SimPlugin(settings, context.run_dir, context.stack, external_arm=external)
        context.shared[_SIM] = plugin
    return plugin


def build_registry() -> DeviceRegistry:
    """The real kinds, and the simulator's, which is each role's default (so no config runs the sim)."""
    registry = DeviceRegistry()
    register_real_kinds(registry)
    for camera in SIM_CAMERAS:
        registry.register("camera", camera, lambda s, ctx: _sim_world(ctx).camera(s), default=True)
    for arm in SIM_ARMS:
        registry.register("arm", arm, lambda s, ctx: _sim_world(ctx).arm(), default=True)
    for i, gun in enumerate(SIM_GUNS):
        registry.register("gun", gun, lambda s, ctx: _sim_world(ctx).gun(s), default=i == 0)
    registry.add_section("sim", SimWorldSettings)
    return registry


REGISTRY = build_registry()


def load_config(path: Path | None) -> CellConfig:
    """The configuration in ``path`` (None: the simulated cell's defaults). Raises ConfigError."""
    return REGISTRY.load(path)


def parse_config(data: dict[str, Any], source: str = "config") -> CellConfig:
    """Validate an already-parsed mapping (a run's snapshot). Raises ConfigError."""
    return REGISTRY.parse(data, source)


# -- a job's cell -----------------------------------------------------------------------------------------
def open_cell(config: CellConfig, run_dir: Path, stack: contextlib.ExitStack) -> CellDevices:
    """Open every configured device inside ``stack`` (arm first: a simulated camera may ride on it).

    Raises:
        DevicesNotConnectedError: one or more devices failed to connect (each failure listed).
    """
    context = BuildContext(config, Path(run_dir), stack)
    failures: dict[str, BaseException] = {}
    context.arm = _open(context, failures, "arm")
    camera = _open(context, failures, "camera")
    gun = _open(context, failures, "gun")
    if failures:
        raise DevicesNotConnectedError(failures)
    plugin: SimPlugin | None = context.shared.get(_SIM)
    base = None if plugin is None or config.base.kind == "fixed" else plugin.base(config.base.kind)
    return CellDevices(camera=camera, arm=context.arm, gun=gun, clock=_clock(plugin, context.arm),
                       site=_site(config, plugin), reachable=arm_reach(config.arm).contains,
                       evaluation=SimEvaluation(plugin) if plugin is not None else None, base=base)


def _open(context: BuildContext, failures: dict[str, BaseException], role: Role) -> Any:
    try:
        device = REGISTRY.build(role, getattr(context.config, role), context)
        return context.stack.enter_context(device)
    except Exception as exc:  # every device's failure is collected and reported together
        failures[role] = exc
        return None


def _clock(plugin: SimPlugin | None, arm: ArmPort) -> JobClock:
    if plugin is None:
        start = time.monotonic()
        return JobClock("wall", lambda: time.monotonic() - start)
    sim_now, advance = plugin.clock(), plugin.cell.clock.advance
    if plugin.cell.arm is not None:
        return JobClock("sim", sim_now, advance, advance)
    arm_start = arm.status().time_s  # a real driver on a fake controller: its clock runs the motion
    last = [0.0]

    def now() -> float:
        """The world's time plus the controller's; the last known value once the controller is gone."""
        with contextlib.suppress(DeviceError):
            last[0] = arm.status().time_s - arm_start
        return sim_now() + last[0]

    return JobClock("sim", now, advance, advance)


def _site(config: CellConfig, plugin: SimPlugin | None) -> Site:
    """The configured site; a simulated arm with none configured uses what the simulator's integrator
    measured (a physical arm can't get here without both sections: the configuration refuses it)."""
    if config.mat is not None:
        outline, top = np.asarray(config.mat.outline_base_mm, dtype=float), float(config.mat.top_z_mm)
    else:
        assert plugin is not None, "a configuration without [mat] validates only for a simulated arm"
        outline, top = plugin.mat_outline_base_mm(), plugin.mat_top_z_mm()
    envelope = config.envelope or EnvelopeConfig(box_min_mm=SIM_ENVELOPE_MIN_MM, box_max_mm=SIM_ENVELOPE_MAX_MM)
    return Site(outline, top, envelope)


class SimEvaluation:
    """The evaluation port over the simulator's world (implements ``cell.evaluation.EvaluationPort``)."""

    def __init__(self, plugin: SimPlugin) -> None:
        self._cell = plugin.cell

    def capture_sidecars(self) -> Mapping[str, Any]:
        truth = self._cell.camera.last_truth
        return {} if truth is None else {TRUTH_FILE: truth}

    def last_tie(self) -> TieEvaluation | None:
        if not self._cell.world.ties:
            return None
        tie = self._cell.world.ties[-1]
        return TieEvaluation(np.array(tie.position_mm), tie.crossing_index, tie.error_mm)

    def true_tie_points(self) -> NDArray[np.float64]:
        return self._cell.world.tie_points_site

    def score(self, skipped_positions_mm: NDArray[np.float64] | None = None) -> EvaluationScore:
        s = self._cell.world.score(skipped_positions_mm)
        return EvaluationScore(crossings_true=s.crossings_true, ties_done=s.ties_done, ties_missed=s.ties_missed,
                               ties_lost=s.ties_lost, double_ties=s.double_ties,
                               ties_off_crossing=s.ties_off_crossing, tie_error_mm_mean=s.tie_error_mm_mean,
                               tie_error_mm_p95=s.tie_error_mm_p95, tie_error_mm_max=s.tie_error_mm_max,
                               off_crossing=tuple(TieEvaluation(np.array(p), None, e) for p, e in s.off_crossing))

    def note_time(self, now_s: float) -> None:
        self._cell.world.note_time(now_s)


def job_calibration(config: CellConfig, devices: CellDevices) -> CellCalibration:
    """The calibration a job runs with: the configured file, checked against the camera and for age; with
    no file, a simulated cell's (``[sim] calibration``): by default what the calibration wizard makes of
    this world, run unattended once and kept in the cache; or an explicitly chosen oracle. Whether it
    passed its validation is for the job to check (``calibration.gates.check_validated``).

    Raises:
        CalibrationFileMissing: no file is configured and the camera is real.
        CalibrationMismatch: the file was made for another camera.
        CalibrationStale: the file is older than ``calibration.max_age_days``.
        CalibrationError: the wizard failed on the simulated world.
    """
    path = config.calibration.path
    if path is not None:
        calibration = load_calibration(path)
        check_matches_camera(calibration, devices.camera.serial)
        check_staleness(calibration, warn_after=None, fail_after=timedelta(days=config.calibration.max_age_days))
        return calibration
    if not isinstance(config.camera, SIM_CAMERAS) or not isinstance(config.sim, SimWorldSettings):
        raise CalibrationFileMissing(
            "a run with a real camera needs a calibration: run `rebar-cell calibrate`, then set "
            "[calibration] path in the configuration")
    if config.sim.calibration == "wizard":
        return sim_wizard_calibration(config)
    from mocks.sim_calibration import perturbed_calibration, true_calibration

    rig = config.sim.rig()  # this world's truth: the oracle knows its true tool offsets
    return perturbed_calibration(rig) if config.sim.calibration == "perturbed" else true_calibration(rig)


def sim_wizard_calibration(config: CellConfig) -> CellCalibration:
    """The calibration the wizard makes of the simulated world ``config`` describes, as a person would have
    made it before the job: run once per world (and per version of the code that makes it) and kept in
    the cache (``$REBAR_CELL_CACHE``, default ``~/.cache/rebar-cell``).

    Raises:
        CalibrationError: the wizard failed or did not pass its checks on this world.
    """
    from cell.calibrate_command import calibrate_sim_world

    assert isinstance(config.sim, SimWorldSettings)
    # The cell's hardware (its systematic errors) makes a calibration; which mat lies there, its size, its
    # clutter or the faults a job meets do not. The wizard validates on the standard mat in front of the
    # arm, as an integrator would before the first job (a mat larger than the arm reaches can't be).
    cell = SimWorldSettings(errors=config.sim.errors, error_seed=config.sim.error_seed,
                            artefacts=config.sim.artefacts)
    path = _cache_dir() / "sim-calibrations" / f"{_fingerprint(cell.model_dump(mode='json'))}.json"
    if path.exists():
        try:
            return load_calibration(path)
        except CalibrationError:
            path.unlink()  # a damaged cache entry is made again
    wizard_config = config.model_copy(update={"sim": cell})
    try:
        saved = calibrate_sim_world(wizard_config, path)
    except (WizardFailed, DeviceError) as exc:
        raise CalibrationError(f"the calibration wizard failed on the simulated world: {exc}") from exc
    if not saved:
        raise CalibrationError("the calibration wizard's checks failed on the simulated world: run `rebar-cell "
                               "calibrate --sim` with this configuration to see which")
    return load_calibration(path)


def _cache_dir() -> Path:
    return Path(os.environ.get("REBAR_CELL_CACHE") or Path.home() / ".cache" / "rebar-cell")


def _fingerprint(world: dict[str, Any]) -> str:
    """The world's settings and the code that calibrates in it (a change to either makes a new entry)."""
    digest = hashlib.sha256(json.dumps(world, sort_keys=True).encode())
    root = Path(__file__).resolve().parents[1]
    for package in ("calibration", "mocks", "vision", "drivers", "motion"):
        for source in sorted((root / package).rglob("*.py")):
            digest.update(source.read_bytes())
    for source in sorted((root / "cell").glob("*.py")):
        if source.name.startswith(("wizard", "calibrate")):
            digest.update(source.read_bytes())
    return digest.hexdigest()[:24]


# -- the calibration wizard's and the validation's cells --------------------------------------------------
@dataclass
class WizardCell:
    """What the calibration wizard drives: the arm and camera (open), who guides the probe, the
    calibration to start from, the board, the arm's reach, and (simulator only) the scoring of the result."""

    arm: ArmPort
    camera: CameraPort
    operator: Any
    initial: CellCalibration
    board: BoardSpec
    reachable: Callable[[NDArray[np.float64]], bool]
    evaluate: Callable[[CalibrationProcedure, dict[str, Any]], dict[str, Any]] | None
    simulated: bool


@contextlib.contextmanager
def wizard_cell(config: CellConfig, *, sim: bool, seed: int, initial_path: Path | None,
                operator: Any = None) -> Iterator[WizardCell]:
    """The simulated calibration cell (a chessboard on the mat area, the sim operator touching it), or the
    configured real arm and camera with ``operator`` (a person at the terminal).

    Raises:
        RealCellRefused: a real calibration without a UR arm, an OAK camera or a starting calibration.
        DevicesNotConnectedError: a device failed to connect.
    """
    if sim:
        from mocks.sim_calibration_cell import build_sim_calibration_cell

        world = config.sim if isinstance(config.sim, SimWorldSettings) else SimWorldSettings()
        rig = build_sim_calibration_cell(world, seed=seed)  # the world [sim] describes, as a job's
        with rig.arm, rig.camera:
            yield WizardCell(rig.arm, rig.camera, rig.operator, rig.initial, rig.board, rig.reachable, rig.evaluate,
                             simulated=True)
        return
    if initial_path is None:
        raise RealCellRefused("the wizard plans its views from a starting calibration: pass --initial FILE "
                              "(a rough one will do, e.g. the camera's factory intrinsics and the CAD mounting)")
    initial = load_calibration(initial_path)
    with _real_arm_and_camera(config) as (arm, camera):
        check_matches_camera(initial, camera.serial)
        yield WizardCell(arm, camera, operator, initial, BoardSpec(), arm_reach(config.arm).contains, None,
                         simulated=False)


@dataclass
class ValidationCell:
    """What the on-mat validation drives: the arm and camera (open), who touches the crossings, and the
    site and reach the job's stations are planned from (the validation looks from the job's stations)."""

    arm: ArmPort
    camera: CameraPort
    operator: Any
    site: Site
    reachable: Callable[[NDArray[np.float64]], bool]


def sim_validation_calibration() -> tuple[CellCalibration, str]:
    """The calibration ``validate --sim`` checks when given none: the simulator's deliberately wrong one."""
    from mocks.rig import SimRig
    from mocks.sim_calibration import perturbed_calibration

    return perturbed_calibration(SimRig()), "sim: deliberately perturbed calibration"


@contextlib.contextmanager
def validation_cell(config: CellConfig, *, sim: bool, seed: int, operator: Any = None) -> Iterator[ValidationCell]:
    """The simulated mat (the sim operator touching true tie points) or the configured real cell.

    Raises:
        RealCellRefused: a real validation without a UR arm and an OAK camera.
        DevicesNotConnectedError: a device failed to connect.
    """
    if sim:
        from mocks.sim_cell import build_sim_cell
        from mocks.sim_operator import SimOperator

        settings = config.sim if isinstance(config.sim, SimWorldSettings) else SimWorldSettings()
        options = settings.options()
        from dataclasses import replace

        options = replace(options, render_seed=options.render_seed + seed)
        with tempfile.TemporaryDirectory(prefix="rebar-validate-") as state_dir:
            cell = build_sim_cell(options, Path(state_dir))
            assert cell.arm is not None
            crossings = cell.world.mat.crossings  # the probe can touch any crossing, blocked for the gun or not
            touch = SimOperator(cell.arm, cell.rig.T_flange_probe, np.random.default_rng(seed + 2000),
                                tie_points_base_mm=apply(cell.world.mat.T_base_mat,
                                                         np.array([c.tie_point_mm for c in crossings])))
            envelope = config.envelope or EnvelopeConfig(box_min_mm=SIM_ENVELOPE_MIN_MM, box_max_mm=SIM_ENVELOPE_MAX_MM)
            site = Site(cell.mat_outline_base_mm(), cell.mat_top_z_mm(), envelope)
            with cell.arm, cell.camera:
                yield ValidationCell(cell.arm, cell.camera, touch, site, cell.rig.reachable)
        return
    with _real_arm_and_camera(config) as (arm, camera):
        yield ValidationCell(arm, camera, operator, _site(config, None), arm_reach(config.arm).contains)


class RealCellRefused(RuntimeError):
    """The configuration does not describe a real cell the wizard can drive (or lacks what it needs)."""


@contextlib.contextmanager
def _real_arm_and_camera(config: CellConfig) -> Iterator[tuple[ArmPort, CameraPort]]:
    if not type(config.arm).physical or config.arm.kind != "ur":
        raise RealCellRefused(f"a real calibration needs a UR arm (arm.kind = 'ur'), the config has "
                              f"{config.arm.kind!r}; use --sim for the simulated cell")
    if config.camera.kind != "oak":
        raise RealCellRefused(f"a real calibration needs the real camera (camera.kind = 'oak'), the config has "
                              f"{config.camera.kind!r}; use --sim for the simulated cell")
    with tempfile.TemporaryDirectory(prefix="rebar-calibrate-") as tmp, contextlib.ExitStack() as stack:
        devices = open_cell(config, Path(tmp), stack)
        yield devices.arm, devices.camera


__all__ = ["REGISTRY", "RealCellRefused", "SimEvaluation", "TieInspector", "ValidationCell", "WizardCell",
           "job_calibration", "load_config", "open_cell", "parse_config", "sim_validation_calibration",
           "validation_cell", "wizard_cell"]
