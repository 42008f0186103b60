"""Safety statuses and robot modes of the fake controller's robot: entering and clearing a stop by the
rules of ``mocks.ur_controller.safety`` (a lesser stop never replaces a graver one), the unlock lock-out,
power and brakes, teach mode and a person guiding the arm in it. Times: simulated s.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from drivers.ur_codes import RobotMode, RuntimeState, SafetyMode
from mocks.ur_controller import safety
from mocks.ur_controller.model_contact import ContactDetection


class SafetyAndModes(ContactDetection):
    """The robot state with its safety statuses and modes. Every public method takes the lock."""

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


__all__ = ["SafetyAndModes"]
