"""The fake robot's start-up settings and its simulated clock."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from drivers.ur_codes import RobotMode
from mocks.trajectory import ToolLimits
from mocks.ur_controller.contact_surface import ContactSurface
from mocks.ur_controller.kinematics import ReachLimit
from mocks.ur_controller.rtde_view import NoiseModel

Matrix4 = NDArray[np.float64]


class SimClock:
    """Simulated seconds since start, running ``scale`` times faster than the wall clock."""

    def __init__(self, scale: float) -> None:
        if scale <= 0:
            raise ValueError(f"time scale must be positive, got {scale}")
        self.scale = scale
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.scale

    def real_seconds(self, sim_seconds: float) -> float:
        return sim_seconds / self.scale


@dataclass
class ModelConfig:
    """Start-up settings of the fake robot (mm, mm/s, radians, simulated seconds).

    ``reduced_tcp_speed_mm_s`` caps the TCP speed of moves started in REDUCED mode (UR's default
    reduced limit). ``noise`` is the arm's measurement noise; ``noise_seed`` makes it repeatable.
    ``tool_limits`` are the tool's angular speed and acceleration limits of linear moves.
    ``contact_surface`` is what the tool can touch (None: nothing, contact moves never stop on contact).
    """

    T_base_flange: Matrix4
    reach: ReachLimit = field(default_factory=ReachLimit)
    time_scale: float = 1.0
    start_mode: RobotMode = RobotMode.RUNNING
    unlock_delay_s: float = 5.0
    power_up_s: float = 1.0
    brake_release_s: float = 1.0
    polyscope_version: str = "5.15.2.112"
    serial_number: str = "20245500123"
    remote_control: bool = True
    reduced_tcp_speed_mm_s: float = 750.0
    noise: NoiseModel = field(default_factory=NoiseModel)
    noise_seed: int | None = None
    tool_limits: ToolLimits = field(default_factory=ToolLimits)
    contact_surface: ContactSurface | None = None

    @property
    def supports_contact(self) -> bool:
        """Whether the control script has contact detection: ur_rtde keeps ``tool_contact`` for 5.4+."""
        major, minor = (int(v) for v in self.polyscope_version.split(".")[:2])
        return (major, minor) >= (5, 4)


def default_flange_pose() -> Matrix4:
    """The fake's default start pose: tool pointing down, 600 mm in front of the base, 400 mm up."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = [600.0, -100.0, 400.0]
    return T
