"""The simulated UR10e: nominal kinematics against UR's published table, a true pose from perturbed DH
parameters, what the arm reports, repeatability, reach, and hand-guiding."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import ProtectiveStopError
from drivers.ports import Tool
from mocks.arm_kinematics import (
    CELL_REFERENCE_JOINTS_RAD,
    UR10E_DH,
    dh_fk,
    nominal_fk,
    nominal_ik,
    nominal_ik_closest,
    solve_ik,
    ur10e_reachable,
)
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_clock import SimClock
from mocks.sim_error_field import kinematic_error_field, mat_grid
from mocks.sim_errors import SimErrors
from motion.poses import tool_down_pose

TIE_POSE = tool_down_pose([700.0, -200.0, -70.0], 1.6)  # the flange above a crossing, gun down


def test_the_librarys_fk_is_urs_published_dh_table() -> None:
    rng = np.random.default_rng(0)
    for q in rng.uniform(-np.pi, np.pi, (50, 6)):
        np.testing.assert_allclose(nominal_fk(q), dh_fk(UR10E_DH, q), atol=1e-9)
    # At zero joints a UR lies stretched along base -X: x = a2 + a3, y = -(d4 + d6), z = d1 - d5.
    np.testing.assert_allclose(nominal_fk(np.zeros(6))[:3, 3], [-612.7 - 571.55, -(174.15 + 116.55), 180.7 - 119.85],
                               atol=1e-9)


def test_ik_gives_every_solution_and_each_reaches_the_pose() -> None:
    solutions = nominal_ik(TIE_POSE)
    assert len(solutions) == 8
    for q in solutions:
        np.testing.assert_allclose(nominal_fk(q), TIE_POSE, atol=1e-6)
    closest = nominal_ik_closest(TIE_POSE, solutions[3] + 0.05)
    assert closest is not None and np.max(np.abs(closest - solutions[3])) < 1e-9  # the branch the arm is in


def test_reach_is_the_nominal_arms_within_its_joint_limits() -> None:
    assert ur10e_reachable(TIE_POSE)
    assert not ur10e_reachable(tool_down_pose([1500.0, 0.0, 0.0]))
    assert not ur10e_reachable(tool_down_pose([0.0, 0.0, 300.0]))  # on the base axis: the shoulder singularity
    free = (-2 * np.pi, 2 * np.pi)
    assert not ur10e_reachable(TIE_POSE, limits_rad=(free, free, (-0.01, 0.01), free, free, free))  # elbow locked


def test_numerical_ik_puts_a_perturbed_arms_flange_on_the_pose() -> None:
    true_dh = SimRig(errors=SimErrors.realistic(4)).true_dh
    q_nominal = nominal_ik_closest(TIE_POSE, CELL_REFERENCE_JOINTS_RAD)
    assert q_nominal is not None
    q = solve_ik(true_dh, TIE_POSE, q_nominal)
    np.testing.assert_allclose(dh_fk(true_dh, q), TIE_POSE, atol=1e-5)
    assert 0.0 < np.max(np.abs(q - q_nominal)) < 0.01


def _arm(errors: SimErrors) -> SimArm:
    arm = SimArm(SimRig(errors=errors), SimClock(), tool_down_pose([600.0, 0.0, 300.0]), seed=3)
    arm.__enter__()
    return arm


def test_the_arm_reports_its_nominal_model_while_the_true_flange_is_elsewhere() -> None:
    arm = _arm(SimErrors.realistic(2))
    arm.select_tool(Tool.GUN, SimRig().T_flange_gun_drawing)
    target = TIE_POSE @ SimRig().T_flange_gun_drawing
    arm.move_linear(target, 250.0, 1200.0)
    np.testing.assert_allclose(arm.tcp_pose(), target, atol=1e-6)  # what the controller believes
    off = np.linalg.norm(arm.true_flange_pose()[:3, 3] - arm.flange_pose()[:3, 3])
    assert 0.1 < off < 2.0
    ideal = _arm(SimErrors.ideal())
    ideal.move_linear(TIE_POSE, 250.0, 1200.0)
    np.testing.assert_allclose(ideal.true_flange_pose(), ideal.flange_pose(), atol=1e-9)


def test_repeatability_scatters_the_true_pose_by_hundredths_of_a_mm() -> None:
    arm = _arm(SimErrors.realistic(1))
    true, reported = [], []
    for k in range(40):
        arm.move_linear(tool_down_pose([650.0 + 20 * (k % 2), -100.0, 100.0]), 250.0, 1200.0)
        if k % 2 == 0:
            true.append(arm.true_flange_pose()[:3, 3])
            reported.append(arm.flange_pose()[:3, 3])
    spread = np.std(np.array(true), axis=0)
    assert np.all((spread > 0.005) & (spread < 0.03))
    assert np.ptp(np.array(reported), axis=0).max() < 1e-6  # the encoders see none of it


def test_a_straight_path_through_the_shoulder_singularity_is_refused_in_a_strict_arm() -> None:
    clock = SimClock()
    arm = SimArm(SimRig(), clock, tool_down_pose([600.0, 100.0, 300.0]), strict_paths=True)
    with arm:
        with pytest.raises(ProtectiveStopError, match="singularity|out of reach"):
            arm.move_linear(tool_down_pose([-600.0, 100.0, 300.0]), 250.0, 1200.0)  # passes over the base
        assert arm.status().protective_stop and clock.now() == 0.0
    lenient = SimArm(SimRig(), SimClock(), tool_down_pose([600.0, 100.0, 300.0]))
    with lenient:
        lenient.move_linear(tool_down_pose([-600.0, 100.0, 300.0]), 250.0, 1200.0)
        assert lenient.joint_space_moves == 1
        np.testing.assert_allclose(lenient.flange_pose()[:3, 3], [-600.0, 100.0, 300.0], atol=1e-6)


def test_hand_guiding_puts_the_true_flange_where_the_person_means_it() -> None:
    arm = _arm(SimErrors.realistic(5))
    arm.set_teach_mode(True)
    arm.jog_to(TIE_POSE)
    np.testing.assert_allclose(arm.true_flange_pose(), TIE_POSE, atol=1e-4)
    assert np.linalg.norm(arm.flange_pose()[:3, 3] - TIE_POSE[:3, 3]) > 0.1  # the report is the model's


def test_the_kinematic_error_over_the_mat_is_a_fraction_of_a_millimetre_to_about_one() -> None:
    yaw = float(np.arctan2(SimRig().T_base_mat[1, 0], SimRig().T_base_mat[0, 0]))
    means, maxima = [], []
    for seed in range(3):
        rig = SimRig(errors=SimErrors.realistic(seed))
        field = kinematic_error_field(rig, rig.T_flange_gun, mat_grid(rig, step_mm=200.0), yaw)
        assert len(field.errors_mm) == len(mat_grid(rig, step_mm=200.0))  # the whole mat is in reach
        means.append(field.mean_mm)
        maxima.append(field.max_mm)
        assert np.ptp(field.errors_mm) > 0.02  # position-dependent, not a constant shift
    assert 0.2 < np.mean(means) < 1.0 and max(maxima) < 1.6
