"""The simulator as a plug-in of the cell: its device kinds, its ``[sim]`` section, and its world.

``cell.compose`` registers these kinds beside the real ones; nothing else in the cell knows them. The
simulated devices share one world (``SimCell``) per job: the mat, the clock, and the wire state in the
run folder. A simulated camera or gun rides on whatever arm the cell has, the sim arm or a real UR
driver talking to the fake controller, so one world scores both.

Kinds: camera ``sim``; arm ``sim``; gun ``sim`` (ties in the world directly), ``sim-mcu`` and
``sim-relay`` (the real serial driver against a firmware simulator on a pseudo-terminal, so the wire
protocol is exercised).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BeforeValidator, Field

from drivers.settings import (
    ArmSettings,
    CameraSettings,
    GunSettings,
    McuGunSettings,
    NonNegative,
    Positive,
    RelayGunSettings,
    Settings,
)
from mocks.faults import FaultDice, FaultPlan, FaultyArm, FaultyCamera, FaultyGun, read_fault_log
from mocks.gun_nose import GunNose
from mocks.rig import SimRig
from mocks.sim_cell import SimCell, SimOptions, build_sim_cell, make_rig
from mocks.sim_errors import SimErrors

SIM_ENVELOPE_MIN_MM = (150.0, -800.0, -420.0)
SIM_ENVELOPE_MAX_MM = (1250.0, 800.0, 800.0)
"""The safety box an integrator would configure for the simulated cell (base frame, mm)."""


def _list_to_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


class SimWorldSettings(Settings):
    """``[sim]``: which mat (``mat_size_mm``: its length along the mat's x and its width, the top layer's
    extent), how the camera misbehaves, the calibration a job runs with when no file is configured
    (``calibration``: "wizard", what the calibration wizard makes of this world, run unattended and cached;
    or an oracle that knows the truth, "true" or "perturbed", for experiments only), the physical gun
    nose that decides which crossings can really be tied (``nose_radius_mm``, ``nose_capture_mm``),
    configured apart from the cell's clearance policy in ``[gun]`` (whose default, 60 mm, keeps a 5 mm
    margin over this nose for the depth check's own error), and the world's systematic errors:
    ``errors = "realistic"`` draws one physical cell's (ToF depth and registration, arm kinematics, tool
    offsets, board print; ``mocks.sim_errors``) from ``error_seed``, the same world for the calibration
    wizard and for a job; ``"ideal"`` has none of them, only the sensors' zero-mean noise."""

    mat_seed: int = 7
    clutter_count: Annotated[int, Field(ge=0)] = 2
    missing_bar_fraction: Annotated[float, Field(ge=0, lt=0.5)] = 0.0
    artefacts: Literal["none", "standard", "hard"] = "standard"
    calibration: Literal["wizard", "true", "perturbed"] = "wizard"
    render_seed: int = 1
    nose_radius_mm: Positive = 55.0
    nose_capture_mm: Positive = 5.0
    mat_size_mm: Annotated[tuple[Positive, Positive], BeforeValidator(_list_to_tuple)] = (1200.0, 800.0)
    faults: FaultPlan = FaultPlan()
    errors: Literal["ideal", "realistic"] = "realistic"
    error_seed: int = 0

    def sim_errors(self) -> SimErrors:
        """The world's systematic errors, drawn from ``error_seed``."""
        return SimErrors.of(self.errors, self.error_seed)

    def options(self) -> SimOptions:
        return SimOptions(mat_seed=self.mat_seed, clutter_count=self.clutter_count,
                          missing_bar_fraction=self.missing_bar_fraction, artefacts=self.artefacts,
                          render_seed=self.render_seed, nose=GunNose(self.nose_radius_mm, self.nose_capture_mm),
                          mat_size_mm=self.mat_size_mm, errors=self.sim_errors())

    def rig(self) -> SimRig:
        """The world's TRUE rig (for the oracle calibration and the wizard's sim cell; never the cell's)."""
        return make_rig(self.options())


class SimCameraSettings(CameraSettings):
    """The simulated ToF: ``exposure_s`` is how long a frame takes on the simulated clock (integration
    and read-out of an OAK ToF frame at 10 fps)."""

    physical: ClassVar[bool] = False
    kind: Literal["sim"] = "sim"
    exposure_s: NonNegative = 0.1


class SimArmSettings(ArmSettings):
    physical: ClassVar[bool] = False
    kind: Literal["sim"] = "sim"


class SimGunSettings(GunSettings):
    physical: ClassVar[bool] = False
    kind: Literal["sim"] = "sim"


class SimMcuGunSettings(McuGunSettings):
    """The real MCU driver against the firmware simulator (no port: a pty is made for it)."""

    physical: ClassVar[bool] = False
    kind: Literal["sim-mcu"] = "sim-mcu"  # type: ignore[assignment]
    port: str = "pty"


class SimRelayGunSettings(RelayGunSettings):
    """The real relay driver against a simulated LCUS-1 relay on a pty."""

    physical: ClassVar[bool] = False
    kind: Literal["sim-relay"] = "sim-relay"  # type: ignore[assignment]
    port: str = "pty"


class SimPlugin:
    """The world of one job, built on first use from ``[sim]`` and the run folder."""

    def __init__(self, settings: SimWorldSettings, run_dir: Path, stack: contextlib.ExitStack,
                 external_arm: Any = None) -> None:
        self.settings = settings
        if external_arm is None:
            self.cell: SimCell = build_sim_cell(settings.options(), run_dir)
        else:
            self.cell = build_sim_cell(settings.options(), run_dir, external_flange_pose=external_arm.flange_pose,
                                       external_steady=lambda: external_arm.status().steady)
        self._stack = stack
        plan = settings.faults
        # Each part of a job draws its own faults: the world's tie count and clock tell the parts apart, and
        # the faults fired so far do when a part was killed before the clock moved (else every part after it
        # would draw the same kill at the same call, for ever).
        stream = (len(self.cell.world.ties), int(self.cell.world.sim_time_s * 1000), len(read_fault_log(run_dir)))
        self.dice = None if plan.empty else FaultDice(plan, stream, log_dir=Path(run_dir))

    def camera(self, settings: SimCameraSettings) -> Any:
        self.cell.camera.exposure_s = settings.exposure_s
        return self.cell.camera if self.dice is None else FaultyCamera(self.cell.camera, self.dice)

    def arm(self) -> Any:
        if self.cell.arm is None:
            raise RuntimeError("the sim world was built on an external arm")
        return self.cell.arm if self.dice is None else FaultyArm(self.cell.arm, self.dice)

    def base(self, kind: Literal["manual", "rail"]) -> Any:
        """What moves the arm's base in this world: a person (manual) or a rail carriage."""
        if self.cell.arm is None:
            raise RuntimeError("a moving base needs the simulated arm (an external arm's controller would not "
                               "know its base moved)")
        from mocks.sim_base import SimBase

        return SimBase(self.cell, kind, seed=self.settings.render_seed)

    def gun(self, settings: GunSettings) -> Any:
        gun = self._gun(settings)
        return gun if self.dice is None else FaultyGun(gun, self.dice, self.cell.gun.land_tie,
                                                      self.cell.gun.cycle_without_wire)

    def _gun(self, settings: GunSettings) -> Any:
        if isinstance(settings, SimMcuGunSettings):
            from drivers.gun_mcu import McuGun
            from mocks.gun_firmware import McuFirmwareSim

            # The MCU outlives the host's process: its fire counter is the one it had when the last part ended.
            firmware = McuFirmwareSim(self.cell.gun.land_tie, fire_counter=self.cell.gun.fire_count)
            port = self._stack.enter_context(firmware).port
            return McuGun(port, ack_timeout_s=settings.ack_timeout_s, done_timeout_s=settings.done_timeout_s)
        if isinstance(settings, SimRelayGunSettings):
            from drivers.gun_relay import RelayGun
            from mocks.gun_firmware import RelayFirmwareSim

            port = self._stack.enter_context(RelayFirmwareSim(self.cell.gun.land_tie)).port
            return RelayGun(port, pulse_s=settings.pulse_s)
        return self.cell.gun

    # -- the site as an integrator would have measured it ----------------------------------------------
    def mat_outline_base_mm(self) -> NDArray[np.float64]:
        return self.cell.mat_outline_base_mm()

    def mat_top_z_mm(self) -> float:
        return self.cell.mat_top_z_mm()

    def clock(self) -> Callable[[], float]:
        return self.cell.clock.now


SIM_CAMERAS: tuple[type[CameraSettings], ...] = (SimCameraSettings,)
SIM_ARMS: tuple[type[ArmSettings], ...] = (SimArmSettings,)
SIM_GUNS: tuple[type[GunSettings], ...] = (SimGunSettings, SimMcuGunSettings, SimRelayGunSettings)
