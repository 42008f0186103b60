"""The device ports: what the cell needs of a camera, an arm and a tying gun.

Each port is a ``typing.Protocol`` with a real implementation in ``drivers/`` and a simulated one in
``mocks/``. Every port is a context manager: ``__enter__`` connects (and releases what it opened if
connecting fails), ``__exit__`` disconnects. Poses are 4x4 matrices in millimetres in the arm's base
frame; no port takes metres or rotation vectors (the UR driver converts at its own boundary).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from motion.waypoint import Waypoint
from vision.capture import Capture


@runtime_checkable
class CameraPort(Protocol):
    """An RGB-D camera whose depth is registered to its colour image."""

    @property
    def serial(self) -> str:
        """The device serial number, written into every capture and matched against calibration."""
        ...

    def capture(self) -> Capture:
        """Take one frame: BGR uint8, depth uint16 mm registered to it, intrinsics, serial, timestamp.

        Raises:
            DeviceTimeoutError: no frame arrived within the camera's deadline.
            DeviceNotConnectedError: the camera is not open.
        """
        ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


class Tool(str, Enum):
    """The tools on the flange; selecting one sets the arm's TCP to it."""

    FLANGE = "flange"
    GUN = "gun"
    PROBE = "probe"
    CAMERA = "camera"


@dataclass(frozen=True)
class ArmStatus:
    """A snapshot of the arm's state.

    ``mode`` is the controller's robot mode ("RUNNING", "IDLE", "POWER_OFF", ...); ``safety`` its safety
    status ("NORMAL", "PROTECTIVE_STOP", "EMERGENCY_STOP", ...). ``steady`` is True when the arm is not
    moving. ``time_s`` is the arm's own clock (simulated time for the sim).
    """

    mode: str
    safety: str
    protective_stop: bool
    emergency_stop: bool
    steady: bool
    time_s: float

    @property
    def ready_for_motion(self) -> bool:
        return self.mode == "RUNNING" and self.safety in ("NORMAL", "REDUCED")  # REDUCED: lower limits, not a stop


@runtime_checkable
class ArmPort(Protocol):
    """A six-axis arm moving its TCP in straight lines."""

    def status(self) -> ArmStatus:
        """Raises DeviceNotConnectedError or DeviceTimeoutError if the arm cannot be read."""
        ...

    def tcp_pose(self) -> NDArray[np.float64]:
        """The current pose of the selected TCP, T_base_tcp (4x4, mm)."""
        ...

    def flange_pose(self) -> NDArray[np.float64]:
        """The current flange pose, T_base_flange (4x4, mm), whatever tool is selected."""
        ...

    def select_tool(self, tool: Tool, T_flange_tool: NDArray[np.float64]) -> None:
        """Make ``tool`` (whose pose on the flange is ``T_flange_tool``, mm) the TCP for later moves."""
        ...

    def move_linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        """Move the TCP in a straight line to ``T_base_tcp`` and return once it has arrived.

        Raises:
            ProtectiveStopError, EmergencyStopError: the arm stopped on the way.
            ReachError: the target is out of reach.
            DeviceTimeoutError: the arm stopped answering.
        """
        ...

    def move_path(self, waypoints: Sequence[Waypoint]) -> None:
        """Move through ``waypoints`` in straight segments, blending at each blend radius; blocks."""
        ...

    def stop(self) -> None:
        """Decelerate to a standstill now."""
        ...

    def set_teach_mode(self, enabled: bool) -> None:
        """Enter or leave teach (freedrive) mode, so a person can guide the arm by hand."""
        ...

    def unlock_protective_stop(self) -> None:
        """Clear a protective stop. Call only after the operator has confirmed that the cell is safe.

        Raises:
            ArmFault: the controller refused (for example, within 5 s of the stop).
        """
        ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


@dataclass(frozen=True)
class Contact:
    """How a guarded move ended: ``touched`` when the tool met something (the force threshold stopped
    it), else it reached the end of its travel; ``T_base_tcp`` (4x4, mm) is where the TCP came to rest."""

    touched: bool
    T_base_tcp: NDArray[np.float64]


@runtime_checkable
class ContactSensingArm(Protocol):
    """An arm that can end a move on contact (UR e-series: ur_rtde ``moveUntilContact``): the gun's nose
    lands on the bar, so the tie height comes from the bar rather than from the depth estimate."""

    def move_until_contact(self, T_base_tcp_end: NDArray[np.float64], speed_mm_s: float,
                           accel_mm_s2: float) -> Contact:
        """Move the TCP in a straight line towards ``T_base_tcp_end``; stop at once on contact, or at the
        end. Blocks until still.

        Raises:
            ProtectiveStopError, EmergencyStopError: the arm stopped otherwise.
            DeviceTimeoutError: the arm stopped answering.
        """
        ...


@runtime_checkable
class JointReadingArm(Protocol):
    """An arm that reports its measured joints, so that a path is judged from the configuration the arm is
    in (its elbow and wrist), not from one its Cartesian pose merely allows. The sim arm does; the UR
    driver does not yet (RTDE ``actual_q`` would serve, once the fake controller's joints are a UR's)."""

    @property
    def joints(self) -> NDArray[np.float64]:
        """The measured joint angles (6,), rad."""
        ...


@dataclass(frozen=True)
class TieResult:
    """The outcome of one tie: ``ok``, the gun's cycle time in seconds, and its fault code if any."""

    ok: bool
    duration_s: float
    fault_code: str | None = None


@dataclass(frozen=True)
class GunHealth:
    """Whether the gun is ready to tie, with a short human-readable detail; and ``fires``, the gun's own
    count of the times it has fired, kept through resets and power cuts (an MCU's counter in non-volatile
    memory), or None when the gun can't count (a relay). Read before a tie and again after a crash, it
    tells whether that tie fired."""

    ready: bool
    detail: str = ""
    fires: int | None = None


@runtime_checkable
class SwitchableGun(Protocol):
    """A gun whose trigger line the host drives and can drive off at any moment (a latching relay): the
    cell calls this when it is told to stop, so that a dying host does not leave the trigger on."""

    def emergency_off(self) -> None:
        """Drive the trigger off now; safe to call at any time, also from a signal handler's path."""
        ...


@runtime_checkable
class GunPort(Protocol):
    """A rebar tying gun triggered by the host."""

    def tie(self) -> TieResult:
        """Fire one tie and wait for its end. Never retried once the gun has acknowledged it.

        Raises:
            GunFault, GunJamError: the gun reported a fault.
            DeviceTimeoutError: the gun stopped answering.
        """
        ...

    def health(self) -> GunHealth:
        """Check the link and the gun's readiness without tying."""
        ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


@runtime_checkable
class BasePort(Protocol):
    """What carries the arm's base from one placement on the mat to the next: a person moving a cart or
    setting the base by crane, or a carriage on a rail the cell drives."""

    @property
    def kind(self) -> str:
        """``"manual"`` (a person moves it; it lands near where asked) or ``"rail"`` (driven; repeatable)."""
        ...

    def move_to(self, T_mat_base: NDArray[np.float64], label: str) -> None:
        """Bring the base to about ``T_mat_base`` (4x4, mm, in the mat's frame); returns once it stands
        there. Where it really stands is for the cell to measure. ``label`` names the placement for a
        person (e.g. "placement 2 of 4, marks P2").

        Raises:
            DeviceError: the move failed or nobody confirmed it.
        """
        ...

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...

