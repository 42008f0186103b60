"""The fake controller's robot: pose, motion, modes, safety, registers and injected faults.

One ``RobotModel`` is shared by every server thread of the fake and guarded by one lock. Time is
simulated: ``SimClock`` runs ``time_scale`` times faster than the wall clock, and all motion and
safety timing (trapezoids, the 5 s unlock lock-out, power-up delays) is in simulated seconds. The RTDE
stream itself runs at the client's requested rate in real time, because the client's read deadline is
real time.

Poses inside are the project's (4x4, mm) and exact (the commanded motion); what RTDE reports adds a
real arm's noise (``rtde_view``). Safety statuses follow the table in ``safety``.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import invert
from drivers.ur_codes import MOTION_SAFETY_MODES, RobotMode, RuntimeState, SafetyMode
from mocks.ur_controller import safety
from mocks.ur_controller.config import ModelConfig, SimClock, default_flange_pose
from mocks.ur_controller.contact import find_touch, touch_legs
from mocks.ur_controller.motion import Motion, TrajectoryLeg
from mocks.ur_controller.rtde_view import (
    CONSTANT_VALUES,
    SPEED_DT_S,
    add_jitter,
    joint_mode,
    offset_pose,
    pose_values,
    robot_status_bits,
)
from mocks.ur_controller.wire import register_index

Matrix4 = NDArray[np.float64]

_OUT_INT_NAMES = [f"output_int_register_{i}" for i in range(48)]
_OUT_DOUBLE_NAMES = [f"output_double_register_{i}" for i in range(48)]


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


class RobotModel:
    """The simulated arm. Every public method takes the lock; callers never hold it themselves."""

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

    def start_motion(self, build: Callable[[Matrix4, float, Matrix4], Motion], flange_targets: list[Matrix4],
                     ) -> bool:
        """Start the motion ``build(start_tcp, t0, T_flange_tcp)`` unless a flange target is out of reach.

        An unreachable target raises a protective stop instead, as the real controller does when its
        planner cannot reach a pose. Returns whether the motion started.
        """
        with self.lock:
            self._invalidate()
            t = self.now()
            self._advance(t)
            if not self.ready_for_motion() or self.teach_mode:
                self.log.append("motion refused: not ready or in teach mode")
                return False
            for T in flange_targets:
                if not self.config.reach.contains(T):
                    d = self.config.reach.distance_mm(T)
                    self._enter_safety(t, SafetyMode.PROTECTIVE_STOP,
                                       f"target {d:.0f} mm from the shoulder, beyond reach "
                                       f"{self.config.reach.reach_mm:.0f} mm")
                    return False
            start_tcp = self._flange_at(t) @ self._T_flange_tcp
            self._flange = self._flange_at(t)
            self._offset_from = self._offset_at(t)
            self._motion = build(start_tcp, t, self._T_flange_tcp.copy())
            self._offset_to = self.config.noise.settle_offset(self._rng)
            self._watch_for_contact(t)
            self.log.append(f"motion {self._motion.kind} for {self._motion.t_end - t:.3f} s")
            return True

    def stop_motion(self, decel: float) -> None:
        with self.lock:
            self._invalidate()
            t = self.now()
            self._advance(t)
            if self._motion is not None:
                self._motion = self._motion.stopped(t, decel)
                self._watch_for_contact(t)

    # ----- contact detection (ur_rtde's startContactDetection / readContactDetection / stop...) -------------
    def _watch_for_contact(self, t: float) -> None:
        """Make the motion just set end on the contact surface if the armed watch would see a contact
        (callers hold the lock). A contact already detected stays detected."""
        watch, motion, surface = self._contact, self._motion, self.config.contact_surface
        if watch is None or not watch.armed or surface is None:
            return
        if watch.detected_at is not None and watch.detected_at <= t:
            return
        watch.detected_at, watch.step_back, watch.untouched = None, 0, None
        if motion is None or len(motion.legs) != 1 or not isinstance(motion.legs[0], TrajectoryLeg):
            return  # joint moves are not checked against the surface
        trajectory = motion.legs[0].trajectory
        touch = find_touch(trajectory, surface, self._touch_rng, t_from=max(t - motion.t0, 0.0))
        if touch is None:
            return
        watch.untouched = motion
        watch.detected_at = motion.t0 + touch.t_detect
        watch.step_back = touch.step_back
        self._motion = Motion(touch_legs(trajectory, touch, surface, self._touch_rng), motion.t0,
                              motion.T_flange_tcp, motion.kind + "+contact")
        self.log.append(f"contact ahead at {np.round(touch.p_entry, 2).tolist()} mm, detected at "
                        f"t={watch.detected_at:.3f} s")

    def start_contact_detection(self) -> bool:
        """Arm the watch (a new one replaces the old); False on a controller without it (before 5.4)."""
        with self.lock:
            self._invalidate()
            if not self.config.supports_contact:
                self.log.append(f"contact detection needs PolyScope 5.4 or later, not "
                                f"{self.config.polyscope_version}: the script has no tool_contact")
                return False
            t = self.now()
            self._advance(t)
            if self._contact is not None and self._contact.untouched is not None and self._contact.armed:
                self._motion = self._contact.untouched
            self._contact = ContactWatch()
            self._watch_for_contact(t)
            self.log.append("contact detection started")
            return True

    def read_contact_detection(self) -> int:
        """The watch's step-back count: > 0 once a contact was detected, else 0."""
        with self.lock:
            t = self.now()
            self._advance(t)
            watch = self._contact
            if watch is None or watch.detected_at is None or t < watch.detected_at:
                return 0
            return watch.step_back

    def stop_contact_detection(self) -> int:
        """Disarm the watch; returns what ``read_contact_detection`` would. A contact that has not
        happened yet no longer ends the motion."""
        with self.lock:
            self._invalidate()
            result = self.read_contact_detection()
            watch = self._contact
            if watch is not None and watch.armed and watch.untouched is not None and result == 0:
                self._motion = watch.untouched
            if watch is not None:
                watch.armed = False
            self.log.append(f"contact detection stopped (step back {result})")
            return result

    def contact_state(self) -> dict[str, Any]:
        """The watch for the fault port's ``state``: armed, detected, and when (simulated s)."""
        with self.lock:
            watch = self._contact
            if watch is None:
                return {"armed": False, "detected": False}
            return {"armed": watch.armed, "detected": self.read_contact_detection() > 0,
                    "detected_at": watch.detected_at, "step_back": watch.step_back}

    def fail_program(self, error: str) -> None:
        """A runtime error in the program (PolyScope's popup): it stops, and so does the arm."""
        with self.lock:
            self._invalidate()
            self.runtime_error = error
            self.runtime_state = RuntimeState.STOPPED
            self.program_generation += 1
            self.log.append(f"runtime error: {error}")
        self.stop_motion(safety.RULES[SafetyMode.PROTECTIVE_STOP].stop_decel_mm_s2 or 0.0)

    # ----- safety and modes ----------------------------------------------------------------------------
    def _enter_safety(self, t: float, status: SafetyMode, reason: str) -> None:
        """Apply ``status``'s rule (callers hold the lock); a lesser stop never replaces a graver one."""
        self._invalidate()
        current, new = safety.rule(self.safety_status), safety.rule(status)
        if current.is_stop and new.severity <= current.severity:
            self.log.append(f"safety {status.name} ignored: already {self.safety_status.name}")
            return
        if new.stop_decel_mm_s2 is not None and self._motion is not None:
            if new.stop_decel_mm_s2 == float("inf"):
                self._flange = self._flange_at(t)
                self._offset_from = self._offset_at(t)
                self._motion = None
            else:
                self._motion = self._motion.stopped(t, new.stop_decel_mm_s2)
                self._watch_for_contact(t)
        if new.program == "stopped" and self.runtime_state in (RuntimeState.PLAYING, RuntimeState.PAUSED):
            self.runtime_state = RuntimeState.STOPPED
            self.program_generation += 1
        elif new.program == "paused" and self.runtime_state == RuntimeState.PLAYING:
            self.runtime_state = RuntimeState.PAUSED
        if new.powers_off:
            self.robot_mode = RobotMode.POWER_OFF
            self._mode_change = None
            self.teach_mode = False
        if status == SafetyMode.PROTECTIVE_STOP:
            self._pstop_time = t
        self.safety_status = status
        self.log.append(f"safety {status.name}: {reason}")

    def enter_safety(self, status: SafetyMode, reason: str = "injected") -> None:
        with self.lock:
            t = self.now()
            self._advance(t)
            self._enter_safety(t, status, reason)

    def clear_safety(self, action: str) -> bool:
        """Leave the current safety status by ``action`` (a ``safety`` action name); False if that is not
        how it is left. A paused program resumes; a stopped one stays stopped."""
        with self.lock:
            self._invalidate()
            t = self.now()
            self._advance(t)
            if safety.rule(self.safety_status).cleared_by != action:
                return False
            if self._motion is not None:
                self._flange = self._flange_at(t)
                self._motion = None
            self.log.append(f"safety {self.safety_status.name} cleared by {action}")
            self.safety_status = SafetyMode.NORMAL
            self._pstop_time = None
            if self.runtime_state == RuntimeState.PAUSED:
                self.runtime_state = RuntimeState.PLAYING
            return True

    def protective_stop(self, reason: str = "injected") -> None:
        self.enter_safety(SafetyMode.PROTECTIVE_STOP, reason)

    def emergency_stop(self, system: bool = False) -> None:
        """The robot's e-stop button (or, with ``system``, the cell's e-stop circuit)."""
        self.enter_safety(SafetyMode.SYSTEM_EMERGENCY_STOP if system else SafetyMode.ROBOT_EMERGENCY_STOP,
                          "emergency stop")

    def clear_emergency_stop(self) -> bool:
        """Release the e-stop button; the arm stays powered off until powered on and brakes released."""
        return self.clear_safety(safety.RELEASE_ESTOP)

    def restart_safety(self) -> str:
        """Dashboard ``restart safety``: clears a violation or fault; the arm comes back powered off."""
        self.clear_safety(safety.RESTART_SAFETY)
        return "Restarting safety"

    def unlock_protective_stop(self) -> tuple[bool, str]:
        with self.lock:
            t = self.now()
            if self.safety_status != SafetyMode.PROTECTIVE_STOP or self._pstop_time is None:
                return False, "Cannot unlock protective stop: the robot is not protective stopped"
            if t - self._pstop_time < self.config.unlock_delay_s:
                return False, (f"Cannot unlock protective stop until {self.config.unlock_delay_s:.0f}s after "
                               "occurrence. Always inspect cause of protective stop before unlocking")
            self.clear_safety(safety.UNLOCK)
            return True, "Protective stop releasing"

    def power_on(self) -> str:
        with self.lock:
            self._invalidate()
            self._advance(self.now())
            if safety.rule(self.safety_status).powers_off:
                return "Powering on"  # the controller accepts the command but the stop keeps it off
            if self.robot_mode in (RobotMode.POWER_OFF,):
                self.robot_mode = RobotMode.POWER_ON
                self._mode_change = (RobotMode.IDLE, self.now() + self.config.power_up_s)
            return "Powering on"

    def power_off(self) -> str:
        with self.lock:
            self._invalidate()
            self.robot_mode = RobotMode.POWER_OFF
            self._mode_change = None
            self.runtime_state = RuntimeState.STOPPED
            self.program_generation += 1
            return "Powering off"

    def brake_release(self) -> str:
        with self.lock:
            self._invalidate()
            self._advance(self.now())
            if safety.rule(self.safety_status).powers_off:
                return "Brake releasing"
            if self.robot_mode == RobotMode.POWER_OFF:
                self.power_on()
                self._mode_change = (RobotMode.RUNNING, self.now() + self.config.power_up_s
                                     + self.config.brake_release_s)
            elif self.robot_mode in (RobotMode.IDLE, RobotMode.POWER_ON):
                target_t = self._mode_change[1] if self._mode_change else self.now()
                self._mode_change = (RobotMode.RUNNING, target_t + self.config.brake_release_s)
            return "Brake releasing"

    def set_teach_mode(self, enabled: bool) -> None:
        with self.lock:
            self._invalidate()
            self.teach_mode = enabled
            self.log.append(f"teach mode {'on' if enabled else 'off'}")

    def hand_guide(self, delta_mm: NDArray[np.float64]) -> bool:
        """A person pushing the arm in teach mode: translate the flange by ``delta_mm`` (base frame)."""
        with self.lock:
            self._invalidate()
            if not self.teach_mode or self.moving():
                return False
            self._flange = self._flange.copy()
            self._flange[:3, 3] += np.asarray(delta_mm, float)
            return True

    # ----- the RTDE view ---------------------------------------------------------------------------------
    def status_bits(self) -> tuple[int, int]:
        """``(robot_status_bits, safety_status_bits)`` as RTDE reports them."""
        with self.lock:
            return robot_status_bits(self.robot_mode, self.runtime_state), safety.status_bits(self.safety_status)

    def snapshot(self) -> dict[str, Any]:
        """Every RTDE output value at this instant, in UR units (cached for a millisecond of wall time)."""
        with self.lock:
            wall = time.monotonic()
            if self._snapshot is not None and wall - self._snapshot[0] < 0.001:
                return self._snapshot[1]
            t = self.now()
            self._advance(t)
            part = self._static_part if self._motion is None else None
            if part is None:
                part = pose_values(self._flange_at(t), self._flange_at(max(t - SPEED_DT_S, 0.0)),
                                   self._T_flange_tcp, self._motion is not None, self._offset_at(t))
                if self._motion is None:
                    self._static_part = part
            robot_bits, safety_bits = self.status_bits()
            values = dict(CONSTANT_VALUES)
            values.update(part)
            add_jitter(values, self.config.noise, self._rng)
            values.update({
                "timestamp": t,
                "robot_mode": int(self.robot_mode), "joint_mode": [joint_mode(self.robot_mode)] * 6,
                "safety_mode": int(self.safety_mode), "safety_status": int(self.safety_status),
                "runtime_state": int(self.runtime_state),
                "robot_status_bits": robot_bits, "safety_status_bits": safety_bits,
            })
            values.update(zip(_OUT_INT_NAMES, self.out_int, strict=True))
            values.update(zip(_OUT_DOUBLE_NAMES, self.out_double, strict=True))
            self._snapshot = (wall, values)
            return values

    def write_inputs(self, values: dict[str, Any]) -> None:
        """Apply one RTDE input package (all of its fields at once, as the controller does)."""
        with self.lock:
            self._invalidate()
            for name, value in values.items():
                reg = register_index(name)
                if reg is None or reg[0] != "input":
                    continue
                if reg[1] == "int":
                    self.in_int[reg[2]] = int(value)
                elif reg[1] == "double":
                    self.in_double[reg[2]] = float(value)

    def poses(self) -> tuple[Matrix4, Matrix4, Matrix4]:
        """``(T_base_flange, T_base_tcp, actual_T_base_tcp)`` now (mm): the commanded poses, and the pose
        the arm reports without its per-sample jitter."""
        with self.lock:
            t = self.now()
            self._advance(t)
            flange = self._flange_at(t)
            actual = offset_pose(flange, self._offset_at(t)) @ self._T_flange_tcp
            return flange.copy(), flange @ self._T_flange_tcp, actual


__all__ = ["ModelConfig", "RobotModel", "SimClock", "default_flange_pose"]
