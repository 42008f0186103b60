"""The cell's configuration: one TOML file, validated strictly.

Every section rejects unknown keys and wrong types (no coercion, no NaN or infinity), so a typo is an
error rather than a silently ignored setting. The device sections (``[camera]``, ``[arm]``, ``[gun]``)
are discriminated by ``kind``: the kinds and their models come from ``cell.registry``, where the real
devices and the simulator's plug-in register. A configuration is therefore always validated through a
registry (``DeviceRegistry.parse``); ``cell.compose.load_config`` uses the cell's own.

A physical arm needs the site described in the file: ``[envelope]`` and ``[mat]`` have no defaults
for a real cell, and no simulator's value ever stands in for them.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, model_validator

from drivers.settings import (
    ArmSettings,
    CameraSettings,
    FilePath,
    GunSettings,
    NonNegative,
    Positive,
    Settings,
    Vec3,
)

MAX_AT_POSE_TOLERANCE_MM = 2.0
"""The interlock's position tolerance can't be configured looser than this (mm)."""


def _list_of_pairs(value: Any) -> Any:
    return [tuple(v) if isinstance(v, list) else v for v in value] if isinstance(value, list) else value


class ConfigError(ValueError):
    """The configuration file is missing, not TOML, or fails validation; the message lists each fault."""


class MotionConfig(Settings):
    """Speeds (mm/s), accelerations (mm/s²) and clearances (mm) of the tie cycle. ``touch_off``: where the
    arm can, the descent ends on contact with the top bar (from ``touch_off_start_mm`` above the
    predicted tie point to ``touch_off_overtravel_mm`` below it, at ``touch_off_speed_mm_s``); a contact
    more than ``contact_drift_limit_mm`` from the prediction pauses the job. From one tie to the next the
    gun hops: ``hop_lift_mm`` straight up off the bar (its jaws clear it), over at ``hop_clearance_mm`` above
    the highest thing the depth maps between the two, and down; where the map can't promise that, it goes
    up to the travel height instead."""

    travel_speed_mm_s: Positive = 250.0
    travel_accel_mm_s2: Positive = 1200.0
    approach_speed_mm_s: Positive = 120.0
    approach_accel_mm_s2: Positive = 1000.0
    approach_height_mm: Positive = 60.0
    travel_height_mm: Positive = 100.0
    blend_mm: NonNegative = 20.0
    station_speed_mm_s: Positive = 300.0
    station_accel_mm_s2: Positive = 1000.0
    at_pose_tolerance_mm: Annotated[float, Field(gt=0, le=MAX_AT_POSE_TOLERANCE_MM)] = 0.5
    touch_off: bool = True
    touch_off_start_mm: Annotated[float, Field(gt=0, le=30.0)] = 5.0
    touch_off_overtravel_mm: Annotated[float, Field(gt=0, le=15.0)] = 8.0
    touch_off_speed_mm_s: Annotated[float, Field(gt=0, le=50.0)] = 40.0
    hop_lift_mm: Annotated[float, Field(ge=5.0)] = 15.0
    hop_clearance_mm: Annotated[float, Field(ge=5.0)] = 10.0
    contact_drift_limit_mm: Annotated[float, Field(gt=0, le=10.0)] = 3.0


class EnvelopeConfig(Settings):
    """The box every commanded point must stay in (base frame, mm), and the lowest height above the mat
    top that the tool may reach (negative lets the gun's tip sit on the top bar, by at most 20 mm)."""

    box_min_mm: Vec3
    box_max_mm: Vec3
    min_height_above_mat_mm: Annotated[float, Field(ge=-20.0)] = -10.0

    @model_validator(mode="after")
    def _box_is_ordered(self) -> EnvelopeConfig:
        if any(lo >= hi for lo, hi in zip(self.box_min_mm, self.box_max_mm, strict=True)):
            raise ValueError(f"envelope box_min_mm {self.box_min_mm} must lie below box_max_mm {self.box_max_mm}")
        return self


class MatConfig(Settings):
    """Where the mat lies: its outline in the base frame's XY plane (mm) and the height of its top."""

    outline_base_mm: Annotated[list[tuple[float, float]], BeforeValidator(_list_of_pairs), Field(min_length=3)]
    top_z_mm: float


class StationConfig(Settings):
    """Camera stations: height above the mat top, the image rim not trusted (mm on the mat), and how far
    inside the view a crossing must lie to be tied from it (half the larger bar spacing plus a bar)."""

    camera_height_mm: Positive = 700.0
    border_margin_mm: NonNegative = 20.0
    crossing_margin_mm: NonNegative = 100.0
    edge_margin_px: NonNegative = 20.0


class BaseConfig(Settings):
    """Where the arm's base stands. ``fixed``: one placement, where it is. ``manual``: a person moves the
    cart (or a crane sets the base) to each placement the cell plans, ``standoff_mm`` outside the mat's
    edges, or over the mat too when ``over_mat``; ``rail``: the cell drives a carriage along a rail from
    ``rail_start_mm`` to ``rail_end_mm`` (mat frame), the base turned ``rail_yaw_deg``. The mat frame is
    the base frame of the first placement, where the base stands when the job starts. Each placement
    after the first overlaps the earlier ones by ``min_overlap_fraction`` of what it reaches, so it can be
    re-localised on crossings already mapped; ``move_uncertainty_mm``/``_deg`` is how far off a move can
    land (a manual one: about 50 mm and 2°)."""

    kind: Literal["fixed", "manual", "rail"] = "fixed"
    standoff_mm: NonNegative = 250.0
    over_mat: bool = True
    rail_start_mm: Vec3 | None = None
    rail_end_mm: Vec3 | None = None
    rail_yaw_deg: float = 0.0
    min_overlap_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.15
    move_uncertainty_mm: Positive = 50.0
    move_uncertainty_deg: Positive = 2.5

    @model_validator(mode="after")
    def _a_rail_has_ends(self) -> BaseConfig:
        if self.kind == "rail" and (self.rail_start_mm is None or self.rail_end_mm is None):
            raise ValueError("base.kind = 'rail' needs rail_start_mm and rail_end_mm (mat frame, mm)")
        return self


class VisionConfig(Settings):
    method: Literal["default", "seed"] = "default"


class CalibrationConfig(Settings):
    path: FilePath | None = None
    max_age_days: Positive = 90.0


class RunConfig(Settings):
    """``verify_ties``: after each placement's tour, the camera looks at the ties it made from close above
    (``cell.runner_inspection``); a tie vision calls untied (a misfire the gun did not report), and that a
    close look does not find tied, is tied once more, then reported."""

    merge_radius_mm: Positive = 25.0
    min_confidence: Annotated[float, Field(ge=0, le=1)] = 0.3
    verify_ties: bool = True


class CellConfig(Settings):
    """The whole configuration. The device fields hold the model of their ``kind``; ``sim`` holds the
    simulator plug-in's section when one is registered (None otherwise, and on a real cell)."""

    camera: CameraSettings
    arm: ArmSettings
    gun: GunSettings
    sim: Settings | None = None
    motion: MotionConfig = MotionConfig()
    envelope: EnvelopeConfig | None = None
    mat: MatConfig | None = None
    stations: StationConfig = StationConfig()
    base: BaseConfig = BaseConfig()
    vision: VisionConfig = VisionConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    run: RunConfig = RunConfig()

    @model_validator(mode="after")
    def _a_physical_arm_needs_its_site(self) -> CellConfig:
        if type(self.arm).physical:
            missing = [name for name in ("envelope", "mat") if getattr(self, name) is None]
            if missing:
                sections = " and ".join(f"[{name}]" for name in missing)
                raise ValueError(f"arm.kind = '{self.arm.kind}' is a real arm: the configuration must describe "
                                 f"its site with {sections} (no simulator default stands in for a real cell)")
            if self.base.kind == "rail":
                raise ValueError("base.kind = 'rail' has no driver for a real rail yet: use 'manual' (a person "
                                 "moves the base to each placement the cell asks for) or 'fixed'")
        return self

    @property
    def is_fully_simulated(self) -> bool:
        return not any(type(device).physical for device in (self.camera, self.arm, self.gun))


def read_toml(path: Path) -> dict[str, Any]:
    """Raises ConfigError: the file is missing or not TOML."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a config file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
