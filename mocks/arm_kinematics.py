"""UR10e kinematics: the nominal model a controller believes, and a perturbed one a real arm has.

A UR controller turns a Cartesian target into joint angles with its kinematic model and reports its TCP
as that model's forward kinematics of the measured joints. A real arm's links and joint zeros differ a
little from that model, so the TRUE flange is somewhere else, by an amount that depends on the joints:
the position-dependent error no hand-eye calibration at one place can remove. This module provides both:

- ``nominal_ik`` / ``nominal_fk``: UR's published DH parameters for the UR10e, through ``ur-analytic-ik``
  (analytic, all 8 solutions; checked against ``dh_fk`` with ``UR10E_DH`` in the tests);
- ``dh_fk``: forward kinematics of any DH table, used with a perturbed one for the truth;
- ``solve_ik``: a numerical refinement from the nominal solution for a perturbed table (what a person's
  hand-guiding achieves: the TRUE flange where they put it);
- ``ur10e_reachable``: whether a flange pose is reachable by the nominal UR10e within its joint limits.

Frames: the UR base frame (z up, the DH frame 0 of UR's table, which is the controller's "base"), the
flange (tool0: DH frame 6). Units mm and rad; the library speaks metres, converted at its boundary here.
This module imports nothing of the simulator, so it could move to ``motion/`` unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ur_analytic_ik
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class DHTable:
    """Standard (Denavit-Hartenberg, UR's convention) parameters of a six-joint arm.

    ``a_mm``, ``d_mm``: link lengths and offsets (mm); ``alpha_rad``: link twists (rad); ``theta_offset_rad``:
    joint zero offsets (rad) added to the joint angles. Each a 6-tuple, joint 1 first.
    """

    a_mm: tuple[float, ...]
    d_mm: tuple[float, ...]
    alpha_rad: tuple[float, ...]
    theta_offset_rad: tuple[float, ...] = (0.0,) * 6

    def __post_init__(self) -> None:
        for name in ("a_mm", "d_mm", "alpha_rad", "theta_offset_rad"):
            if len(getattr(self, name)) != 6:
                raise ValueError(f"{name} needs 6 values, got {len(getattr(self, name))}")

    def perturbed(self, delta_a_mm: ArrayLike, delta_d_mm: ArrayLike, delta_alpha_rad: ArrayLike,
                  delta_theta_rad: ArrayLike) -> DHTable:
        """This table with each parameter shifted by the given (6,) deltas."""
        def add(base: tuple[float, ...], delta: ArrayLike) -> tuple[float, ...]:
            return tuple(float(x) for x in np.asarray(base, float) + np.asarray(delta, float).reshape(6))
        return DHTable(add(self.a_mm, delta_a_mm), add(self.d_mm, delta_d_mm), add(self.alpha_rad, delta_alpha_rad),
                       add(self.theta_offset_rad, delta_theta_rad))


UR10E_DH = DHTable(
    a_mm=(0.0, -612.7, -571.55, 0.0, 0.0, 0.0),
    d_mm=(180.7, 0.0, 0.0, 174.15, 119.85, 116.55),
    alpha_rad=(np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0),
)
"""UR's published DH parameters for the UR10e (Universal Robots, "DH parameters for calculations of
kinematics and dynamics", support article; the same table as in ``ur-analytic-ik``)."""

UR10E_JOINT_LIMITS_RAD = ((-2 * np.pi, 2 * np.pi),) * 6
"""Every UR10e joint turns ±360° (UR10e technical specifications)."""

CELL_REFERENCE_JOINTS_RAD = (np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)
"""The posture whose IK branch the cell works in: elbow up, wrist down, tool at the floor, the arm facing
base +X (where the mat lies; a UR at zero joints stretches along base -X). Of the 8 IK solutions of a start
pose, the arm takes the one nearest this; from then on, the one nearest its current joints."""


def dh_fk(table: DHTable, joints_rad: ArrayLike) -> NDArray[np.float64]:
    """T_base_flange (4x4, mm) of ``table`` at ``joints_rad`` (6,)."""
    q = np.asarray(joints_rad, dtype=float).reshape(6) + np.asarray(table.theta_offset_rad)
    T = np.eye(4)
    for theta, d, a, alpha in zip(q, table.d_mm, table.a_mm, table.alpha_rad, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct],
                          [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])
    return T


def nominal_fk(joints_rad: ArrayLike) -> NDArray[np.float64]:
    """T_base_flange (4x4, mm) of the nominal UR10e at ``joints_rad`` (6,)."""
    T = np.array(ur_analytic_ik.ur10e.forward_kinematics(*np.asarray(joints_rad, dtype=float).reshape(6)))
    T[:3, 3] *= 1000.0
    return T


def _to_metres(T_base_flange: ArrayLike) -> NDArray[np.float64]:
    T = np.array(T_base_flange, dtype=np.float64, order="C").reshape(4, 4)
    T[:3, 3] /= 1000.0
    return T


def nominal_ik(T_base_flange: ArrayLike) -> list[NDArray[np.float64]]:
    """All joint solutions (each (6,), rad, in [-pi, pi]) of the nominal UR10e for a flange pose (4x4, mm);
    empty when the pose is out of reach."""
    return [np.asarray(q, dtype=float) for q in ur_analytic_ik.ur10e.inverse_kinematics(_to_metres(T_base_flange))]


def nominal_ik_closest(T_base_flange: ArrayLike, joints_rad: ArrayLike) -> NDArray[np.float64] | None:
    """The nominal solution nearest ``joints_rad`` (the arm's current joints), or None if out of reach."""
    sols = ur_analytic_ik.ur10e.inverse_kinematics_closest(_to_metres(T_base_flange),
                                                           *np.asarray(joints_rad, dtype=float).reshape(6))
    return np.asarray(sols[0], dtype=float) if sols else None


def within_limits(joints_rad: ArrayLike,
                  limits_rad: tuple[tuple[float, float], ...] = UR10E_JOINT_LIMITS_RAD) -> bool:
    q = np.asarray(joints_rad, dtype=float).reshape(6)
    return all(lo <= x <= hi for x, (lo, hi) in zip(q, limits_rad, strict=True))


def ur10e_reachable(T_base_flange: ArrayLike,
                    limits_rad: tuple[tuple[float, float], ...] = UR10E_JOINT_LIMITS_RAD) -> bool:
    """Whether the nominal UR10e can put its flange at ``T_base_flange`` (4x4, mm, UR base frame) with every
    joint within ``limits_rad``. Pure: no arm state. A solution in [-pi, pi] shifted by a turn is also
    tried, so a limit narrower than ±360° on a joint is honoured."""
    for q in nominal_ik(T_base_flange):
        for shift in (0.0, 2 * np.pi, -2 * np.pi):
            candidate = q.copy()
            ok = True
            for i, (lo, hi) in enumerate(limits_rad):
                if lo <= candidate[i] <= hi:
                    continue
                if lo <= candidate[i] + shift <= hi:
                    candidate[i] += shift
                else:
                    ok = False
                    break
            if ok:
                return True
    return False


def pose_error(T_a: NDArray[np.float64], T_b: NDArray[np.float64]) -> NDArray[np.float64]:
    """(6,) difference T_a - T_b: translation (mm) and a small-angle rotation vector (rad), base frame."""
    dR = T_a[:3, :3] @ T_b[:3, :3].T
    w = 0.5 * np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
    return np.concatenate([T_a[:3, 3] - T_b[:3, 3], w])


def solve_ik(table: DHTable, T_base_flange: ArrayLike, joints_guess_rad: ArrayLike, *, tol_mm: float = 1e-6,
             max_iterations: int = 10) -> NDArray[np.float64]:
    """Joints at which ``table``'s flange is at ``T_base_flange`` (4x4, mm), by Gauss-Newton from
    ``joints_guess_rad`` (the nominal solution: a perturbed table is a few mm and mrad from it, so two or
    three steps converge). Rotation errors are weighted by 1000 mm/rad.

    Raises:
        ValueError: no convergence (a singular or unreachable pose).
    """
    target = np.asarray(T_base_flange, dtype=float)
    q = np.asarray(joints_guess_rad, dtype=float).reshape(6).copy()
    weight = np.array([1.0, 1.0, 1.0, 1000.0, 1000.0, 1000.0])
    for _ in range(max_iterations):
        err = pose_error(target, dh_fk(table, q)) * weight
        if np.max(np.abs(err)) < tol_mm:
            return q
        J = np.empty((6, 6))
        h = 1e-7
        base = dh_fk(table, q)
        for j in range(6):
            dq = q.copy()
            dq[j] += h
            J[:, j] = pose_error(dh_fk(table, dq), base) * weight / h
        q = q + np.linalg.lstsq(J, err, rcond=None)[0]
    raise ValueError(f"no joint solution within {tol_mm} mm for flange at {np.round(target[:3, 3], 1).tolist()} mm")
