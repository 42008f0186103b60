"""The fake controller's robot state and how it moves on in simulated time: the commanded flange pose,
the motion under way, the arm's deviation from the commanded pose, the modes and registers, and the
cache of RTDE values. ``ContactWatch`` is ur_rtde's contact-detection thread as the state holds it.

The layers above add contact detection (``model_contact``), safety and modes (``model_safety``), and the
motion commands and RTDE view (``model.RobotModel``). Poses: 4x4, mm; times: simulated s.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import invert
from drivers.ur_codes import MOTION_SAFETY_MODES, RobotMode, RuntimeState, SafetyMode
from mocks.ur_controller import safety
from mocks.ur_controller.config import ModelConfig, SimClock
from mocks.ur_controller.motion import Motion

Matrix4 = NDArray[np.float64]


@dataclass
class ContactWatch:
    """ur_rtde's contact-detection thread: ``armed`` until a contact or ``stopContactDetection``.

    ``detected_at`` (simulated s) is when the current motion will detect (or detected) a contact;
    ``step_back`` is what the script reports from then on. ``untouched`` is the motion as it would run
    without the contact, restored if detection is stopped before the contact happens.
    """

    armed: bool = True
    detected_at: float | None = None
    step_back: int = 0
    untouched: Motion | None = None


class ModelState:
    """The simulated arm's state, and its pose and time. Every public method takes the lock; callers never
    hold it themselves."""

    def __init__(self, config: ModelConfig) -> None:
        self.config = config
        self.clock = SimClock(config.time_scale)
        self.lock = threading.RLock()
        self._flange = np.array(config.T_base_flange, dtype=float)
        self._T_flange_tcp = np.eye(4)
        self._motion: Motion | None = None
        self.robot_mode = config.start_mode
        self.safety_status = SafetyMode.NORMAL
        self.remote_control = config.remote_control
        self._pstop_time: float | None = None
        self._mode_change: tuple[RobotMode, float] | None = None
        self.teach_mode = False
        self.runtime_state = RuntimeState.STOPPED
        self.runtime_error: str | None = None  # the last program error, as PolyScope's popup would show it
        self.program_generation = 0
        self.out_int = [0] * 48
        self.out_double = [0.0] * 48
        self.in_int = [0] * 48
        self.in_double = [0.0] * 48
        self.stall_until = 0.0  # wall-clock (monotonic) time until which RTDE data is withheld
        self.log: deque[str] = deque(maxlen=200)
        self.command_counts: dict[int, int] = {}
        self._rng = np.random.default_rng(config.noise_seed)
        self._offset_from = np.zeros(6)  # the arm's deviation from the commanded pose (rtde_view.NoiseModel)
        self._offset_to = config.noise.settle_offset(self._rng)
        self._snapshot: tuple[float, dict[str, Any]] | None = None
        self._static_part: dict[str, Any] | None = None  # pose-derived values while nothing moves
        self._contact: ContactWatch | None = None
        self._touch_rng = np.random.default_rng(None if config.noise_seed is None else config.noise_seed + 1)

    # ----- time and pose ---------------------------------------------------------------------------
    def _invalidate(self) -> None:
        """Forget cached RTDE values after a state change (callers hold the lock)."""
        self._snapshot = None
        self._static_part = None

    def now(self) -> float:
        return self.clock.now()

    @property
    def safety_mode(self) -> SafetyMode:
        """RTDE ``safety_mode``: ``safety_status`` with the e-Series-only stops folded into SAFEGUARD_STOP."""
        return safety.rule(self.safety_status).mode

    def _advance(self, t: float) -> None:
        watch = self._contact
        if watch is not None and watch.armed and watch.detected_at is not None and t >= watch.detected_at:
            watch.armed = False  # the script's contact thread ends once it has seen the contact
            self.log.append(f"contact detected (step back {watch.step_back})")
        if self._motion is not None and self._motion.done(t):
            self._flange = self._motion.tcp_pose(t) @ invert(self._motion.T_flange_tcp)
            self._motion = None
            self._offset_from = self._offset_to
            self._invalidate()
        if self._mode_change is not None and t >= self._mode_change[1]:
            self.robot_mode = self._mode_change[0]
            self._mode_change = None

    def _flange_at(self, t: float) -> Matrix4:
        if self._motion is not None:
            return self._motion.tcp_pose(t) @ invert(self._motion.T_flange_tcp)
        return self._flange

    def _offset_at(self, t: float) -> NDArray[np.float64]:
        """The arm's deviation from the commanded pose: it drifts to each move's new rest offset en route."""
        motion = self._motion
        if motion is None or motion.t_end <= motion.t0:
            return self._offset_from if motion is None else self._offset_to
        f = min(max((t - motion.t0) / (motion.t_end - motion.t0), 0.0), 1.0)
        return self._offset_from + f * (self._offset_to - self._offset_from)

    def flange_pose(self) -> Matrix4:
        """The commanded flange pose now (exact, no measurement noise)."""
        with self.lock:
            t = self.now()
            self._advance(t)
            return self._flange_at(t).copy()

    def tcp_pose(self) -> Matrix4:
        with self.lock:
            return self.flange_pose() @ self._T_flange_tcp

    @property
    def T_flange_tcp(self) -> Matrix4:
        with self.lock:
            return self._T_flange_tcp.copy()

    def moving(self) -> bool:
        with self.lock:
            self._advance(self.now())
            return self._motion is not None

    def set_tcp(self, T_flange_tcp: Matrix4) -> None:
        with self.lock:
            self._invalidate()
            self._T_flange_tcp = np.array(T_flange_tcp, dtype=float)
            self.log.append("set_tcp")

    def ready_for_motion(self) -> bool:
        """Whether a program may run and the arm move: RUNNING, with safety NORMAL or REDUCED."""
        with self.lock:
            self._advance(self.now())
            return self.robot_mode == RobotMode.RUNNING and self.safety_status in MOTION_SAFETY_MODES

    def tcp_speed_limit_mm_s(self) -> float | None:
        """The TCP speed limit in force for new moves (REDUCED mode), None when there is none."""
        with self.lock:
            return self.config.reduced_tcp_speed_mm_s if self.safety_status == SafetyMode.REDUCED else None


__all__ = ["ContactWatch", "Matrix4", "ModelState"]
