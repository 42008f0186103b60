"""The cell's configuration: one TOML file, validated strictly.

Every section rejects unknown keys, so a typo is an error rather than a silently ignored setting. With
no file at all, the defaults describe the simulated cell, so ``rebar-cell run`` works out of the box.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

Vec3 = tuple[float, float, float]
Positive = Annotated[float, Field(gt=0)]


class ConfigError(ValueError):
    """The configuration file is missing, not TOML, or fails validation; the message lists each fault."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CameraConfig(_Section):
    kind: Literal["sim", "oak", "replay"] = "sim"
    source: Path | None = None
    device_id: str | None = None
    fps: Positive = 10.0
    timeout_s: Positive = 3.0

    @model_validator(mode="after")
    def _replay_needs_source(self) -> CameraConfig:
        if self.kind == "replay" and self.source is None:
            raise ValueError("camera.kind = 'replay' needs camera.source (a folder of captures)")
        return self


class ArmConfig(_Section):
    """The arm, and the sphere (about its shoulder, base frame, mm) that its flange can reach."""

    kind: Literal["sim", "ur"] = "sim"
    host: str = "127.0.0.1"
    connect_timeout_s: Positive = 5.0
    shoulder_mm: Vec3 = (0.0, 0.0, 181.0)
    reach_mm: Positive = 1300.0


class GunConfig(_Section):
    """The tying gun. ``simulate_firmware`` (sim world only) runs the real serial driver against a
    firmware simulator on a pseudo-terminal instead of a port, so the wire protocol is exercised."""

    kind: Literal["sim", "mcu", "relay"] = "sim"
    port: str | None = None
    simulate_firmware: bool = False
    ack_timeout_s: Positive = 0.2
    done_timeout_s: Positive = 2.0
    relay_pulse_s: Positive = 0.35

    @model_validator(mode="after")
    def _serial_needs_port(self) -> GunConfig:
        if self.simulate_firmware and self.kind == "sim":
            raise ValueError("gun.simulate_firmware needs gun.kind = 'mcu' or 'relay' (the driver to run)")
        if self.kind in ("mcu", "relay") and not self.port and not self.simulate_firmware:
            raise ValueError(f"gun.kind = '{self.kind}' needs gun.port (e.g. /dev/serial/by-id/...)")
        return self


class SimConfig(_Section):
    """The simulated world: which mat, how the camera misbehaves, and the starting calibration."""

    mat_seed: int = 7
    clutter_count: Annotated[int, Field(ge=0)] = 2
    missing_bar_fraction: Annotated[float, Field(ge=0, lt=0.5)] = 0.0
    artefacts: Literal["none", "standard", "hard"] = "standard"
    calibration: Literal["true", "perturbed"] = "true"
    render_seed: int = 1


class MotionConfig(_Section):
    """Speeds (mm/s), accelerations (mm/s²) and clearances (mm) of the tie cycle."""

    travel_speed_mm_s: Positive = 250.0
    travel_accel_mm_s2: Positive = 1200.0
    approach_speed_mm_s: Positive = 120.0
    approach_accel_mm_s2: Positive = 1000.0
    approach_height_mm: Positive = 60.0
    travel_height_mm: Positive = 100.0
    blend_mm: Annotated[float, Field(ge=0)] = 20.0
    station_speed_mm_s: Positive = 300.0
    station_accel_mm_s2: Positive = 1000.0
    at_pose_tolerance_mm: Positive = 0.5


class EnvelopeConfig(_Section):
    """The box every commanded point must stay in (base frame, mm), and the lowest height above the mat
    top that the tool may reach (negative lets the gun's tip sit on the top bar)."""

    box_min_mm: Vec3 = (150.0, -800.0, -420.0)
    box_max_mm: Vec3 = (1250.0, 800.0, 800.0)
    min_height_above_mat_mm: float = -10.0

    @model_validator(mode="after")
    def _box_is_ordered(self) -> EnvelopeConfig:
        if any(lo >= hi for lo, hi in zip(self.box_min_mm, self.box_max_mm, strict=True)):
            raise ValueError(f"envelope box_min_mm {self.box_min_mm} must lie below box_max_mm {self.box_max_mm}")
        return self


class MatConfig(_Section):
    """Where the mat lies: its outline in the base frame's XY plane (mm) and the height of its top."""

    outline_base_mm: list[tuple[float, float]] | None = None
    top_z_mm: float | None = None


class StationConfig(_Section):
    """Camera stations: height above the mat top, the image rim not trusted (mm on the mat), and how far
    inside the view a crossing must lie to be tied from it (half the larger bar spacing plus a bar)."""

    camera_height_mm: Positive = 700.0
    border_margin_mm: Annotated[float, Field(ge=0)] = 20.0
    crossing_margin_mm: Annotated[float, Field(ge=0)] = 100.0
    edge_margin_px: Annotated[float, Field(ge=0)] = 20.0


class VisionConfig(_Section):
    method: Literal["default", "seed"] = "default"


class CalibrationConfig(_Section):
    path: Path | None = None
    max_age_days: Positive = 90.0


class RunConfig(_Section):
    merge_radius_mm: Positive = 25.0
    min_confidence: Annotated[float, Field(ge=0, le=1)] = 0.3


class CellConfig(_Section):
    camera: CameraConfig = CameraConfig()
    arm: ArmConfig = ArmConfig()
    gun: GunConfig = GunConfig()
    sim: SimConfig = SimConfig()
    motion: MotionConfig = MotionConfig()
    envelope: EnvelopeConfig = EnvelopeConfig()
    mat: MatConfig = MatConfig()
    stations: StationConfig = StationConfig()
    vision: VisionConfig = VisionConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    run: RunConfig = RunConfig()

    @property
    def is_fully_simulated(self) -> bool:
        return self.camera.kind == "sim" and self.gun.kind == "sim"


def load_config(path: Path | None) -> CellConfig:
    """Read and validate a TOML config; ``None`` gives the simulated cell's defaults.

    Raises:
        ConfigError: the file is missing, is not TOML, or has unknown keys or wrong types.
    """
    if path is None:
        return CellConfig()
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    return parse_config(data, source=str(path))


def parse_config(data: dict[str, object], source: str = "config") -> CellConfig:
    """Validate an already-parsed mapping. Raises ConfigError listing every fault with its key path."""
    try:
        return CellConfig.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            where = ".".join(str(p) for p in err["loc"]) or "(top level)"
            message = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
            lines.append(f"  {where}: {message}")
        raise ConfigError(f"{source}: invalid configuration:\n" + "\n".join(lines)) from None
