"""An arm port that refuses, before sending anything, every motion that would leave the safety envelope.

The runner only ever holds this wrapper, never the raw arm, so no code path can move the arm without
the check. Each commanded pose and every straight segment between poses (starting from where the TCP is
now) is checked, for the TCP and for the other tool points carried on the flange.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Self

import numpy as np
from numpy.typing import NDArray

from calibration.transforms import invert
from drivers.ports import ArmPort, ArmStatus, Contact, ContactSensingArm, Tool
from motion.envelope import SafetyEnvelope
from motion.waypoint import Waypoint


class GuardedArm:
    """Wraps an ArmPort; ``flange_points_mm`` are points on the flange (flange frame) also kept inside."""

    def __init__(self, arm: ArmPort, envelope: SafetyEnvelope, flange_points_mm: NDArray[np.float64]) -> None:
        self._arm = arm
        self._envelope = envelope
        self._flange_points = np.atleast_2d(np.asarray(flange_points_mm, dtype=float))
        self._T_flange_tcp = np.eye(4)
        self._passed: NDArray[np.float64] | None = None  # start, tool and waypoints of the last path passed

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    @property
    def raw(self) -> ArmPort:
        return self._arm

    def status(self) -> ArmStatus:
        return self._arm.status()

    def tcp_pose(self) -> NDArray[np.float64]:
        return self._arm.tcp_pose()

    def flange_pose(self) -> NDArray[np.float64]:
        return self._arm.flange_pose()

    def select_tool(self, tool: Tool, T_flange_tool: NDArray[np.float64]) -> None:
        self._arm.select_tool(tool, T_flange_tool)
        self._T_flange_tcp = np.asarray(T_flange_tool, dtype=float)

    def move_linear(self, T_base_tcp: NDArray[np.float64], speed_mm_s: float, accel_mm_s2: float) -> None:
        self.move_path([Waypoint(T_base_tcp, speed_mm_s, accel_mm_s2, 0.0)])

    def move_path(self, waypoints: Sequence[Waypoint]) -> None:
        """Raises motion.envelope.EnvelopeViolation, naming the waypoint, before any motion is sent."""
        self.check_path(waypoints)
        if len(waypoints) == 1:
            w = waypoints[0]
            self._arm.move_linear(w.T_base_tcp, w.speed_mm_s, w.accel_mm_s2)
        else:
            self._arm.move_path(waypoints)

    def check_path(self, waypoints: Sequence[Waypoint]) -> None:
        """Raises motion.envelope.EnvelopeViolation. The same path from the same pose with the same tool,
        checked just before, is not checked twice."""
        start = self._arm.tcp_pose()
        poses = np.stack([start, self._T_flange_tcp, *(np.asarray(w.T_base_tcp, dtype=float) for w in waypoints)])
        if self._passed is not None and self._passed.shape == poses.shape and np.array_equal(self._passed, poses):
            return
        self._passed = None
        self._envelope.check_path(waypoints, start=start, label="move", tool_points_tcp_mm=self._tool_points_in_tcp())
        self._passed = poses

    def check_pose(self, T_base_tcp: NDArray[np.float64], label: str) -> None:
        """Check one pose of the current tool, with the flange points it carries (raises EnvelopeViolation)."""
        self._envelope.check_pose(T_base_tcp, label, tool_points_tcp_mm=self._tool_points_in_tcp())

    def move_until_contact(self, T_base_tcp_end: NDArray[np.float64], speed_mm_s: float,
                           accel_mm_s2: float) -> Contact:
        """A guarded move, checked against the envelope to its far end before it is sent.

        Raises:
            EnvelopeViolation: the move would leave the envelope.
            TypeError: the arm can't end a move on contact.
        """
        if not isinstance(self._arm, ContactSensingArm):
            raise TypeError(f"{type(self._arm).__name__} can't end a move on contact")
        self.check_path([Waypoint(T_base_tcp_end, speed_mm_s, accel_mm_s2, 0.0, "descend")])
        return self._arm.move_until_contact(T_base_tcp_end, speed_mm_s, accel_mm_s2)

    def lowest_tcp_z_mm(self, xy_mm: NDArray[np.float64]) -> float:
        """The lowest base z the envelope lets the TCP reach at a plan point (mm)."""
        return self._envelope.lowest_z_mm(xy_mm)

    @property
    def senses_contact(self) -> bool:
        return isinstance(self._arm, ContactSensingArm)

    def stop(self) -> None:
        self._arm.stop()

    def set_teach_mode(self, enabled: bool) -> None:
        self._arm.set_teach_mode(enabled)

    def unlock_protective_stop(self) -> None:
        self._arm.unlock_protective_stop()

    def _tool_points_in_tcp(self) -> NDArray[np.float64]:
        """The flange origin and the configured flange points, in the TCP frame (the TCP is always checked)."""
        T_tcp_flange = invert(self._T_flange_tcp)
        on_flange = np.vstack([np.zeros((1, 3)), self._flange_points])
        return on_flange @ T_tcp_flange[:3, :3].T + T_tcp_flange[:3, 3]
