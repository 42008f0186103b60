"""The fake controller's robot: pose, motion, modes, safety, registers and injected faults.

One ``RobotModel`` is shared by every server thread of the fake and guarded by one lock. Time is
simulated: ``SimClock`` runs ``time_scale`` times faster than the wall clock, and all motion and
safety timing (trapezoids, the 5 s unlock lock-out, power-up delays) is in simulated seconds. The RTDE
stream itself runs at the client's requested rate in real time, because the client's read deadline is
real time.

Poses inside are the project's (4x4, mm) and exact (the commanded motion); what RTDE reports adds a
real arm's noise (``rtde_view``). Safety statuses follow the table in ``safety``.

``RobotModel`` is built in layers, each a module: the state and how it moves on in time
(``model_state``), ur_rtde's contact detection (``model_contact``), safety and modes (``model_safety``);
this module adds the motion commands and the RTDE view.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from drivers.ur_codes import RuntimeState, SafetyMode
from mocks.ur_controller import safety
from mocks.ur_controller.config import ModelConfig, SimClock, default_flange_pose
from mocks.ur_controller.model_safety import SafetyAndModes
from mocks.ur_controller.model_state import ContactWatch, Matrix4
from mocks.ur_controller.motion import Motion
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

_OUT_INT_NAMES = [f"output_int_register_{i}" for i in range(48)]
_OUT_DOUBLE_NAMES = [f"output_double_register_{i}" for i in range(48)]


class RobotModel(SafetyAndModes):
    """The simulated arm. Every public method takes the lock; callers never hold it themselves."""

    # ----- motion ---------------------------------------------------------------------------------------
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

    def fail_program(self, error: str) -> None:
        """A runtime error in the program (PolyScope's popup): it stops, and so does the arm."""
        with self.lock:
            self._invalidate()
            self.runtime_error = error
            self.runtime_state = RuntimeState.STOPPED
            self.program_generation += 1
            self.log.append(f"runtime error: {error}")
        self.stop_motion(safety.RULES[SafetyMode.PROTECTIVE_STOP].stop_decel_mm_s2 or 0.0)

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


__all__ = ["ContactWatch", "ModelConfig", "RobotModel", "SimClock", "default_flange_pose"]
