"""The fake robot as RTDE reports it: UR units, constant fields, and a real arm's measurement noise.

A real arm never reports exactly the pose it was sent to, nor exactly zero speed at rest: it settles
within its repeatability (about ±0.03–0.05 mm on a UR) of each target, and its encoders jitter by a
few micrometres and micrometres per second from sample to sample. The fake does the same, so a driver
that waits for an exact pose or for zero speed fails here as it would on a robot. ``target_*`` fields
stay exact, as the controller's own set-points are.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from drivers.ur_codes import RobotMode, RobotStatusBit, RuntimeState
from drivers.ur_units import MM_PER_M, pose_to_ur
from mocks.ur_controller.kinematics import joints_from_flange

Matrix4 = NDArray[np.float64]
_ZEROS6 = [0.0] * 6
SPEED_DT_S = 0.004  # the finite difference behind the reported speeds (simulated seconds)

# RTDE outputs this fake holds constant (currents, voltages, I/O, payload ...).
CONSTANT_VALUES: dict[str, Any] = {
    "target_qdd": _ZEROS6, "target_current": _ZEROS6, "target_moment": _ZEROS6, "actual_qdd": _ZEROS6,
    "actual_current": [0.5] * 6, "actual_moment": _ZEROS6, "joint_control_output": _ZEROS6,
    "actual_TCP_force": _ZEROS6, "actual_digital_input_bits": 0, "joint_temperatures": [32.0] * 6,
    "actual_execution_time": 0.2, "actual_tool_accelerometer": [0.0, 0.0, 9.81],
    "speed_scaling": 1.0, "target_speed_fraction": 1.0, "actual_momentum": 0.0,
    "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0, "actual_robot_current": 1.2,
    "actual_joint_voltage": [48.0] * 6, "actual_digital_output_bits": 0,
    "standard_analog_input0": 0.0, "standard_analog_input1": 0.0,
    "standard_analog_output0": 0.0, "standard_analog_output1": 0.0,
    "ft_raw_wrench": _ZEROS6, "payload": 0.0, "payload_cog": [0.0, 0.0, 0.0], "payload_inertia": _ZEROS6,
    "output_bit_registers0_to_31": 0, "output_bit_registers32_to_63": 0,
}


@dataclass(frozen=True)
class NoiseModel:
    """Measurement noise of the fake arm (mm, mm/s, radians; 0 turns a term off).

    ``repeatability_mm``: each move settles at a fresh offset, uniform within ±this per axis, from its
    target. ``repeatability_rad``: the same for the orientation (per rotation-vector component).
    ``jitter_mm``, ``jitter_rad``: per-sample noise (normal, this sigma) on the reported pose.
    ``speed_jitter_mm_s``, ``speed_jitter_rad_s``: per-sample noise (normal, this sigma) on the
    reported TCP speed, so a resting arm reads a small non-zero speed.
    """

    repeatability_mm: float = 0.03
    repeatability_rad: float = 2e-5
    jitter_mm: float = 0.002
    jitter_rad: float = 2e-6
    speed_jitter_mm_s: float = 0.01
    speed_jitter_rad_s: float = 1e-4

    def settle_offset(self, rng: np.random.Generator) -> NDArray[np.float64]:
        """A new rest offset ``[dx, dy, dz (mm), rx, ry, rz (rad)]``."""
        return np.concatenate([rng.uniform(-1, 1, 3) * self.repeatability_mm,
                               rng.uniform(-1, 1, 3) * self.repeatability_rad])


def offset_pose(T: Matrix4, offset: NDArray[np.float64]) -> Matrix4:
    """``T`` (4x4, mm) displaced by ``offset`` = [dx, dy, dz (mm), rotation vector (rad) in the base frame]."""
    out = np.array(T, dtype=float)
    out[:3, 3] += offset[:3]
    out[:3, :3] = Rotation.from_rotvec(offset[3:]).as_matrix() @ out[:3, :3]
    return out


def pose_values(flange: Matrix4, flange_before: Matrix4, T_flange_tcp: Matrix4, moving: bool,
                offset: NDArray[np.float64]) -> dict[str, Any]:
    """The pose-derived RTDE values (UR units) without per-sample jitter.

    ``flange`` is the commanded flange pose now, ``flange_before`` ``SPEED_DT_S`` earlier; ``offset`` is
    the arm's current deviation from it (see ``NoiseModel``).
    """
    tcp = flange @ T_flange_tcp
    actual_flange = offset_pose(flange, offset)
    actual_tcp = actual_flange @ T_flange_tcp
    target_pose = pose_to_ur(tcp)
    speed = [0.0] * 6
    q_target = joints_from_flange(flange).tolist()
    qd = [0.0] * 6
    if moving:
        tcp_before = flange_before @ T_flange_tcp
        before = pose_to_ur(tcp_before)
        lin = [(a - b) / SPEED_DT_S for a, b in zip(target_pose[:3], before[:3], strict=True)]
        omega = (Rotation.from_matrix(tcp[:3, :3] @ tcp_before[:3, :3].T).as_rotvec() / SPEED_DT_S).tolist()
        speed = lin + omega
        qd = ((np.asarray(q_target) - joints_from_flange(flange_before)) / SPEED_DT_S).tolist()
    return {"target_q": q_target, "target_qd": qd, "actual_q": joints_from_flange(actual_flange).tolist(),
            "actual_qd": qd, "actual_TCP_pose": pose_to_ur(actual_tcp), "actual_TCP_speed": speed,
            "target_TCP_pose": target_pose, "target_TCP_speed": speed}


def add_jitter(values: dict[str, Any], noise: NoiseModel, rng: np.random.Generator) -> None:
    """Add per-sample encoder noise to the ``actual_*`` pose, speed and joint fields, in place (UR units)."""
    sigma = np.array([noise.jitter_mm / MM_PER_M] * 3 + [noise.jitter_rad] * 3
                     + [noise.speed_jitter_mm_s / MM_PER_M] * 3 + [noise.speed_jitter_rad_s] * 9)
    z = rng.standard_normal(18) * sigma  # one draw per sample: this runs at up to 500 Hz per stream
    values["actual_TCP_pose"] = (np.asarray(values["actual_TCP_pose"], float) + z[:6]).tolist()
    values["actual_TCP_speed"] = (np.asarray(values["actual_TCP_speed"], float) + z[6:12]).tolist()
    values["actual_qd"] = (np.asarray(values["actual_qd"], float) + z[12:]).tolist()


def robot_status_bits(robot_mode: RobotMode, runtime_state: RuntimeState) -> int:
    """RTDE ``robot_status_bits``: powered, and a program running."""
    bits = 0
    if robot_mode in (RobotMode.POWER_ON, RobotMode.IDLE, RobotMode.RUNNING, RobotMode.BACKDRIVE):
        bits |= 1 << RobotStatusBit.POWER_ON
    if runtime_state == RuntimeState.PLAYING:
        bits |= 1 << RobotStatusBit.PROGRAM_RUNNING
    return bits


def joint_mode(robot_mode: RobotMode) -> int:
    """RTDE ``joint_mode`` of every joint for a robot mode (253 running, 255 idle, 239 powered off)."""
    return {RobotMode.RUNNING: 253, RobotMode.IDLE: 255, RobotMode.POWER_ON: 255}.get(robot_mode, 239)
