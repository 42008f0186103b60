"""What each kind of device is configured with: one validated settings model per ``kind``.

The cell's TOML has one section per device role (``[camera]``, ``[arm]``, ``[gun]``), and the section's
``kind`` picks the model that validates the rest of it, so a relay gun has no MCU keys and a typo is an
error (``extra="forbid"``). Values are strict: no silent coercion of ``"250"`` into 250.0 or of ``true``
into 1, and NaN and infinity are refused. The models here are the real devices'; the simulator adds its
own kinds (``mocks.cell_plugin``), and ``cell.registry`` puts them all together.

Nothing here imports a device SDK, so a config can be validated on a machine without depthai or ur_rtde.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field


def _list_to_tuple(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value


Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]
Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_list_to_tuple)]
"""A 3-vector; TOML and JSON give lists, which become tuples before the strict check of each value."""
FilePath = Annotated[Path, Field(strict=False)]
"""A path: TOML gives strings, which are the one coercion allowed."""


class Settings(BaseModel):
    """Every config model: frozen, unknown keys refused, strict types, finite numbers only."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class DeviceSettings(Settings):
    """A device role's settings. ``physical`` says whether the kind drives real hardware, whose cell
    must then describe its own site (``[envelope]``, ``[mat]``) instead of borrowing a simulator's."""

    physical: ClassVar[bool] = True
    kind: str


# -- cameras ---------------------------------------------------------------------------------------
class CameraSettings(DeviceSettings):
    """``timeout_s``: how long a capture may wait for its frame before the camera counts as failed;
    ``settle_s``: how long the cell waits after the arm stops before it takes a frame (the camera's
    mount rings for a moment after a move; a UR10e's settles in about a quarter of a second)."""

    timeout_s: Positive = 3.0
    settle_s: NonNegative = 0.25


class OakCameraSettings(CameraSettings):
    """A Luxonis OAK ToF over depthai: depth aligned to the colour camera."""

    kind: Literal["oak"] = "oak"
    device_id: str | None = None
    fps: Annotated[float, Field(gt=0, le=30)] = 10.0
    width: int = 1280
    height: int = 720
    tof_profile: Literal["low", "mid", "high"] = "mid"


class ReplayCameraSettings(CameraSettings):
    """Recorded capture folders served in order (CI, demos, re-running a site's data)."""

    physical: ClassVar[bool] = False
    kind: Literal["replay"] = "replay"
    source: FilePath
    loop: bool = False


# -- arms --------------------------------------------------------------------------------------------
class ArmSettings(DeviceSettings):
    """The sphere (about the shoulder, base frame, mm) that the cell believes the flange can reach."""

    shoulder_mm: Vec3 = (0.0, 0.0, 181.0)
    reach_mm: Positive = 1300.0


class URArmSettings(ArmSettings):
    """A Universal Robots arm over ur_rtde. ``upper_registers`` moves the driver's RTDE registers to
    24-47 when a fieldbus (PROFINET, EtherNet/IP) already holds the lower ones."""

    kind: Literal["ur"] = "ur"
    host: str
    connect_timeout_s: Positive = 5.0
    upper_registers: bool = False
    path_start_timeout_s: Positive = 5.0


# -- guns --------------------------------------------------------------------------------------------
class GunSettings(DeviceSettings):
    """The tying gun, and the room its nose needs: no crossing is planned where something stands more
    than ``clearance_height_mm`` above the tie point within ``clearance_radius_mm`` of it (mm)."""

    clearance_radius_mm: Positive = 60.0
    clearance_height_mm: Positive = 15.0


class McuGunSettings(GunSettings):
    """A gun triggered by a microcontroller speaking the line protocol of docs/gun-mcu-protocol.md."""

    kind: Literal["mcu"] = "mcu"
    port: str
    ack_timeout_s: Positive = 0.2
    done_timeout_s: Positive = 2.0
    boot_timeout_s: Positive = 3.0
    allow_protocol_1: bool = False


class RelayGunSettings(GunSettings):
    """A gun whose trigger is wired to an LCUS-1 USB relay (latching, never replies)."""

    kind: Literal["relay"] = "relay"
    port: str
    pulse_s: Annotated[float, Field(gt=0, le=1.0)] = 0.35
    guard: bool = True


REAL_CAMERAS: tuple[type[CameraSettings], ...] = (OakCameraSettings, ReplayCameraSettings)
REAL_ARMS: tuple[type[ArmSettings], ...] = (URArmSettings,)
REAL_GUNS: tuple[type[GunSettings], ...] = (McuGunSettings, RelayGunSettings)
