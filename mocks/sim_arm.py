"""A simulated UR10e: joint-space moves solved with the nominal kinematics, a true pose from perturbed ones.

A real controller turns each Cartesian target into joints with its kinematic model, and reports its pose
as that model's forward kinematics of the measured joints. So does this arm: a target flange pose (the
TCP target through the TCP the cell selected) is solved with the NOMINAL UR10e kinematics, nearest the
current joints; ``flange_pose`` and ``tcp_pose`` REPORT the nominal model. Where the flange really is,
``true_flange_pose``, is the forward kinematics of the rig's TRUE (perturbed) DH table at those joints,
scattered per move by the arm's repeatability. The simulated camera renders from, and the gun ties at,
the true pose; the cell only ever sees the reported one.

It enforces what a real controller would: a target that the nominal arm cannot reach within its joint
limits triggers a protective stop and the move is refused; no motion in a protective or emergency stop,
or in teach mode. With ``strict_paths`` (the job's world), so does a straight path that passes out of
reach or through a singularity on the way, as a UR's linear move would; without it (the default, which the
calibration wizard's cell uses) such a move is run in joint space instead and counted in
``joint_space_moves``. ``move_until_contact`` ends a straight move
where the tool's true tip meets the world's surface (``mocks.mat_surface``). Moves are timed on the
simulated clock with a trapezoidal profile along the TCP path (and about the rotation); it never sleeps.

Frames: the UR base frame; mm and rad.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Self

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from calibration.transforms import invert, rotation_angle_deg
from drivers.errors import DeviceNotConnectedError, EmergencyStopError, ProtectiveStopError
from drivers.ports import ArmStatus, Contact, Tool
from mocks.arm_kinematics import (
    CELL_REFERENCE_JOINTS_RAD,
    dh_fk,
    nominal_fk,
    nominal_ik_closest,
    solve_ik,
    within_limits,
)
from mocks.mat_surface import ContactSurface
from mocks.rig import SimRig
from mocks.sim_clock import SimClock
from motion.move_cost import MoveProfile, move_time_s
from motion.waypoint import Waypoint

ANGULAR_SPEED_RAD_S = 1.0
ANGULAR_ACCEL_RAD_S2 = 2.0
PATH_CHECK_STEP_MM = 25.0
"""A straight move is checked for reach at points this far apart (and every 5° of rotation)."""
MAX_JOINT_STEP_RAD = 0.5
"""A joint turning more than this between two checked points means the path crosses a singularity."""
CONTACT_STEP_MM = 0.5
"""A guarded move looks for contact at points this far apart along the path, then bisects."""
TIP_RADIUS_MM = {Tool.GUN: 10.0, Tool.PROBE: 1.0}
"""The contact ball of each tool, whose lowest point is its TCP: the gun's rounded nose shoe, the probe's
ruby ball. Other tools touch with a point."""


@dataclass(frozen=True)
class ArmSample:
    """One logged arm pose: sim time (s), the reported T_base_flange and the true one (mm)."""

    time_s: float
    T_base_flange: NDArray[np.float64]
    T_base_flange_true: NDArray[np.float64]


class SimArm:
    """Implements ``drivers.ports.ArmPort`` and ``ContactSensingArm`` on a simulated clock.

    Args:
        rig: the true geometry and the world's errors (kinematics, repeatability, tools, contact).
        clock: the simulated clock the moves advance.
        T_base_flange: the start pose (4x4, mm), solved with the nominal kinematics.
        surface: what a guarded move can land on (None: nothing; the move runs to its end).
        seed: seeds the repeatability scatter and the contact noise.
        strict_paths: refuse (protective stop) a straight path the arm cannot follow, not only its target.

    Raises:
        ValueError: the start pose is out of the nominal arm's reach.
    """

    def __init__(self, rig: SimRig, clock: SimClock, T_base_flange: NDArray[np.float64], *,
                 surface: ContactSurface | None = None, seed: int = 0, strict_paths: bool = False) -> None:
        self._rig = rig
        self._strict_paths = strict_paths
        self.joint_space_moves = 0
        self._clock = clock
        self._true_dh = rig.true_dh
        self._exact = not rig.errors.has_kinematic_error and rig.errors.repeatability_sigma_mm == 0
        self._rng = np.random.default_rng([int(seed), 0xA4])
        self.surface = surface
        q = nominal_ik_closest(T_base_flange, CELL_REFERENCE_JOINTS_RAD)
        if q is None:
            raise ValueError(f"start pose {np.round(np.asarray(T_base_flange)[:3, 3], 1).tolist()} mm is out of reach")
        self._joints = q
        self._T_base_flange = nominal_fk(q)
        self._T_true = self._true_pose(q, scatter=False)
        self._T_flange_tcp = np.eye(4)
        self._tool = Tool.FLANGE
        self._connected = False
        self._protective_stop = False
        self._emergency_stop = False
        self._teach_mode = False
        self.commands: list[tuple[str, NDArray[np.float64]]] = []
        self.trajectory: list[ArmSample] = []

    def __enter__(self) -> Self:
        self._connected = True
        return self

    def __exit__(self, *exc: object) -> None:
        self._connected = False

    # -- reading ---------------------------------------------------------------------------------
    def status(self) -> ArmStatus:
        self._require_connected()
        safety = "EMERGENCY_STOP" if self._emergency_stop else (
            "PROTECTIVE_STOP" if self._protective_stop else "NORMAL")
        return ArmStatus(mode="RUNNING", safety=safety, protective_stop=self._protective_stop,
                         emergency_stop=self._emergency_stop, steady=True, time_s=self._clock.now())

    def tcp_pose(self) -> NDArray[np.float64]:
        """The selected TCP as the controller's nominal model puts it (4x4, mm)."""
        self._require_connected()
        return self._T_base_flange @ self._T_flange_tcp

    def flange_pose(self) -> NDArray[np.float64]:
        """The flange as the controller's nominal model puts it (4x4, mm): what a real arm reports."""
        self._require_connected()
        return self._T_base_flange.copy()

    def true_flange_pose(self) -> NDArray[np.float64]:
        """Where the flange really is (4x4, mm): for the simulated camera and gun, never for the cell."""
        return self._T_true.copy()

    @property
    def joints(self) -> NDArray[np.float64]:
        """The measured joint angles (6,), rad."""
        return self._joints.copy()

    @property
    def tool(self) -> Tool:
        return self._tool

    # -- commanding ------------------------------------------------------------------------------
    def select_tool(self, tool: Tool, T_flange_tool: NDArray[np.float64]) -> None:
        self._require_connected()
        self._tool = tool
        self._T_flange_tcp = np.array(T_flange_tool, dtype=float)

    def move_linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        self.move_path([Waypoint(np.asarray(T_base_tcp, dtype=float), speed_mm_s, accel_mm_s2, 0.0)])

    def move_path(self, waypoints: Sequence[Waypoint]) -> None:
        """Run the path; blended corners are not stopped at, so a blended run is timed as one move.

        Raises:
            ProtectiveStopError: a target or the path to it is out of reach (nothing moves), or a stop is on.
            EmergencyStopError: the emergency stop is on.
        """
        self._require_motion_allowed()
        targets = [np.asarray(w.T_base_tcp, dtype=float) @ invert(self._T_flange_tcp) for w in waypoints]
        joints: list[NDArray[np.float64]] = []
        q, start = self._joints, self._T_base_flange
        for w, target in zip(waypoints, targets, strict=True):
            self.commands.append(("move", w.T_base_tcp))
            q = self._solve_path(start, target, q)
            joints.append(q)
            start = target
        run_length, run_angle, start = 0.0, 0.0, self._T_base_flange
        for w, target, q in zip(waypoints, targets, joints, strict=True):
            run_length += float(np.linalg.norm(target[:3, 3] - start[:3, 3]))
            run_angle += np.radians(rotation_angle_deg(start[:3, :3], target[:3, :3]))
            start = target
            if w.blend_mm <= 0.0 or w is waypoints[-1]:
                duration = max(
                    float(move_time_s(run_length, MoveProfile(w.speed_mm_s, w.accel_mm_s2))),
                    float(move_time_s(run_angle, MoveProfile(ANGULAR_SPEED_RAD_S, ANGULAR_ACCEL_RAD_S2))),
                )
                self._clock.advance(duration)
                run_length, run_angle = 0.0, 0.0
            self._set_joints(q, scatter=True)

    def move_until_contact(self, T_base_tcp_end: NDArray[np.float64], speed_mm_s: float,
                           accel_mm_s2: float) -> Contact:
        """Move the TCP straight towards ``T_base_tcp_end`` (4x4, mm) and stop where the tool's TRUE tip
        first meets the surface, a force-threshold overshoot past it (a fraction of a mm, with a little
        noise); or at the end if nothing is met. The contact is decided at the true tip (true kinematics,
        true tool offset); the pose returned is what the arm reports (its nominal model). Blocks; timed on
        the simulated clock.

        Raises:
            ProtectiveStopError: the end or the path is out of reach, or a stop is on.
            EmergencyStopError: the emergency stop is on.
        """
        self._require_motion_allowed()
        end = np.asarray(T_base_tcp_end, dtype=float) @ invert(self._T_flange_tcp)
        self.commands.append(("move_until_contact", np.asarray(T_base_tcp_end, dtype=float)))
        start, q0 = self._T_base_flange.copy(), self._joints
        q_end = self._solve_path(start, end, q0)
        length = float(np.linalg.norm(end[:3, 3] - start[:3, 3]))
        s_contact = self._first_contact(start, end, q0, length)
        if s_contact is None:
            s_stop, q_stop = 1.0, q_end
        else:
            e = self._rig.errors
            overshoot = max(e.contact_overshoot_mm + e.contact_latency_s * speed_mm_s
                            + self._rng.normal(0.0, e.contact_noise_mm), 0.0)
            s_stop = min(s_contact + overshoot / max(length, 1e-9), 1.0)
            q_stop = self._joints_at(start, end, s_stop, q0)
        self._clock.advance(float(move_time_s(s_stop * length, MoveProfile(speed_mm_s, accel_mm_s2))))
        self._set_joints(q_stop, scatter=s_contact is None)
        return Contact(touched=s_contact is not None, T_base_tcp=self._T_base_flange @ self._T_flange_tcp)

    def stop(self) -> None:
        self._require_connected()

    def set_teach_mode(self, enabled: bool) -> None:
        self._require_connected()
        self._teach_mode = enabled

    def unlock_protective_stop(self) -> None:
        self._require_connected()
        self._protective_stop = False

    def jog_to(self, T_base_flange: NDArray[np.float64], duration_s: float = 2.0) -> None:
        """Move the flange as a person would in teach mode (no speed profile; for the sim operator). The
        person puts the REAL arm where they mean it, so ``T_base_flange`` (4x4, mm) is the TRUE flange
        pose; the arm then reports its nominal model of the joints that took it there.

        Raises:
            ProtectiveStopError: not in teach mode, or the pose is out of reach.
        """
        if not self._teach_mode:
            raise ProtectiveStopError("arm", "hand-guiding is only possible in teach mode")
        T = np.asarray(T_base_flange, dtype=float)
        q = nominal_ik_closest(T, self._joints)
        if q is None:
            raise ProtectiveStopError("arm", f"flange position {np.round(T[:3, 3], 1).tolist()} mm is out of reach")
        if not self._exact:
            q = solve_ik(self._true_dh, T, q)
        self._clock.advance(duration_s)
        self._set_joints(q, scatter=False)

    # -- fault injection for tests ---------------------------------------------------------------
    def inject_protective_stop(self) -> None:
        self._protective_stop = True

    def inject_emergency_stop(self, active: bool = True) -> None:
        self._emergency_stop = active

    # -- internals -------------------------------------------------------------------------------
    def _true_pose(self, q: NDArray[np.float64], scatter: bool) -> NDArray[np.float64]:
        if self._exact:
            return nominal_fk(q)
        T = dh_fk(self._true_dh, q)
        sigma = self._rig.errors.repeatability_sigma_mm
        if scatter and sigma > 0:
            T[:3, 3] += self._rng.normal(0.0, sigma, 3)
        return T

    def _set_joints(self, q: NDArray[np.float64], scatter: bool) -> None:
        self._joints = np.asarray(q, dtype=float)
        self._T_base_flange = nominal_fk(self._joints)
        self._T_true = self._true_pose(self._joints, scatter)
        self.trajectory.append(ArmSample(self._clock.now(), self._T_base_flange.copy(), self._T_true.copy()))

    def _out_of_reach(self, detail: str) -> ProtectiveStopError:
        self._protective_stop = True
        return ProtectiveStopError("arm", detail, code="C153A0")

    def _solve_path(self, start: NDArray[np.float64], end: NDArray[np.float64],
                    q: NDArray[np.float64]) -> NDArray[np.float64]:
        """The joints at ``end`` reached along the straight path from ``start`` (both flange, nominal): the
        joints follow the path, as a controller's linear move does, so the branch is the one the path keeps.

        Raises:
            ProtectiveStopError: the end, or a point on the way, is out of reach or past a singularity.
        """
        q_end = nominal_ik_closest(end, q)
        if q_end is None or not within_limits(q_end):
            raise self._out_of_reach(f"target flange position {np.round(end[:3, 3], 1).tolist()} mm is out of reach")
        distance = float(np.linalg.norm(end[:3, 3] - start[:3, 3]))
        angle = rotation_angle_deg(start[:3, :3], end[:3, :3])
        steps = int(max(np.ceil(distance / PATH_CHECK_STEP_MM), np.ceil(angle / 5.0), 1))
        previous = q
        for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
            q_s = nominal_ik_closest(_interpolate(start, end, float(s)), previous)
            if q_s is None or np.max(np.abs(q_s - previous)) > MAX_JOINT_STEP_RAD or not within_limits(q_s):
                if self._strict_paths:
                    raise self._out_of_reach(f"the straight path to {np.round(end[:3, 3], 1).tolist()} mm passes "
                                             f"out of reach or through a singularity")
                self.joint_space_moves += 1
                return q_end
            previous = q_s
        return previous

    def _joints_at(self, start: NDArray[np.float64], end: NDArray[np.float64], s: float,
                   q_near: NDArray[np.float64]) -> NDArray[np.float64]:
        T = _interpolate(start, end, s)
        q = nominal_ik_closest(T, q_near)
        if q is None:
            raise self._out_of_reach(f"the straight path to {np.round(end[:3, 3], 1).tolist()} mm passes "
                                     f"{np.round(T[:3, 3], 1).tolist()} mm, out of reach")
        return q

    def _true_tool(self) -> NDArray[np.float64]:
        if self._tool == Tool.GUN:
            return self._rig.T_flange_gun
        if self._tool == Tool.PROBE:
            return self._rig.T_flange_probe
        return self._T_flange_tcp

    def _first_contact(self, start: NDArray[np.float64], end: NDArray[np.float64], q0: NDArray[np.float64],
                       length: float) -> float | None:
        """Path parameter (0..1) where the true tip first meets the surface, or None."""
        if self.surface is None:
            return None
        surface = self.surface
        tool = self._true_tool()
        radius = TIP_RADIUS_MM.get(self._tool, 0.0)
        cache: dict[float, NDArray[np.float64]] = {0.0: q0}

        def gap(s: float, q_near: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            q = q0 if s == 0.0 else self._joints_at(start, end, s, q_near)
            cache[s] = q
            tip = (self._true_pose(q, scatter=False) @ tool)[:3, 3]
            return float(tip[2] - surface.top_z_mm(tip[:2], radius)), q

        g, q = gap(0.0, q0)
        if g <= 0.0:
            return 0.0
        steps = max(int(np.ceil(length / CONTACT_STEP_MM)), 1)
        lo = 0.0
        for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
            g, q_s = gap(float(s), q)
            if g <= 0.0:
                hi = float(s)
                for _ in range(30):
                    mid = 0.5 * (lo + hi)
                    if gap(mid, cache[lo])[0] <= 0.0:
                        hi = mid
                    else:
                        lo = mid
                return hi
            lo, q = float(s), q_s
        return None

    def _require_connected(self) -> None:
        if not self._connected:
            raise DeviceNotConnectedError("arm", "sim arm used before connecting")

    def _require_motion_allowed(self) -> None:
        self._require_connected()
        if self._emergency_stop:
            raise EmergencyStopError("arm", "emergency stop is active; release it to continue")
        if self._protective_stop:
            raise ProtectiveStopError("arm", "protective stop is active; the operator must unlock it")
        if self._teach_mode:
            raise ProtectiveStopError("arm", "arm is in teach mode; leave it before commanding motion")


def _interpolate(start: NDArray[np.float64], end: NDArray[np.float64], s: float) -> NDArray[np.float64]:
    """The pose a fraction ``s`` along the straight line (and the shortest rotation) from start to end."""
    T = np.eye(4)
    T[:3, 3] = (1.0 - s) * start[:3, 3] + s * end[:3, 3]
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], end[:3, :3]])))
    T[:3, :3] = slerp([s]).as_matrix()[0]
    return T
