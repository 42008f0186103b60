"""Can the arm follow a path's straight moves? Checked before the path is sent.

A tool pose at each end of a straight move may be reachable while the move between them is not: the
line can pass out of reach, or so near a singularity (the wrist over the shoulder's axis, say) that the
joints would have to jump. A UR stops such a move with a protective stop; the cell checks first, with
the arm's nominal kinematics, following one joint branch along the line as the controller does (from
the cell's working configuration), and goes another way when the line fails.

Frames: base, mm; waypoints are TCP poses, ``T_flange_tcp`` the tool on the flange.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from motion.poses import inverse
from motion.ur_kinematics import CELL_REFERENCE_JOINTS_RAD, nominal_ik_closest, within_limits
from motion.waypoint import Waypoint

STEP_MM = 20.0
"""The line is checked every this many mm (and every 5° of the tool's turn)."""
MAX_JOINT_STEP_RAD = 0.4
"""A joint moving more than this between two checks means the line passes a singularity."""


def straight_moves_feasible(T_base_tcp_start: ArrayLike, waypoints: Sequence[Waypoint],
                            T_flange_tcp: ArrayLike, joints_now_rad: ArrayLike | None = None) -> bool:
    """Whether every straight move of the path, from ``T_base_tcp_start``, keeps within reach and clear of
    singularities (blends only shorten the way near corners: the corners' lines are checked). From the
    arm's own joints ``joints_now_rad`` when it reports them (the branch it is really on), else from the
    cell's working configuration."""
    T_tcp_flange = inverse(np.asarray(T_flange_tcp, dtype=float))
    here = np.asarray(T_base_tcp_start, dtype=float) @ T_tcp_flange
    q = nominal_ik_closest(here, CELL_REFERENCE_JOINTS_RAD if joints_now_rad is None else joints_now_rad)
    if q is None:
        return False
    for w in waypoints:
        there = np.asarray(w.T_base_tcp, dtype=float) @ T_tcp_flange
        q = _follow(here, there, q)
        if q is None:
            return False
        here = there
    return True


def _follow(start: NDArray[np.float64], end: NDArray[np.float64], q: NDArray[np.float64]) -> NDArray[np.float64] | None:
    distance = float(np.linalg.norm(end[:3, 3] - start[:3, 3]))
    turn = Rotation.from_matrix(start[:3, :3]).inv() * Rotation.from_matrix(end[:3, :3])
    steps = int(max(np.ceil(distance / STEP_MM), np.ceil(np.degrees(turn.magnitude()) / 5.0), 1))
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], end[:3, :3]])))
    for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
        T = np.eye(4)
        T[:3, :3] = slerp([s]).as_matrix()[0]
        T[:3, 3] = start[:3, 3] + s * (end[:3, 3] - start[:3, 3])
        nxt = nominal_ik_closest(T, q)
        if nxt is None or not within_limits(nxt) or float(np.max(np.abs(nxt - q))) > MAX_JOINT_STEP_RAD:
            return None
        q = nxt
    return q
