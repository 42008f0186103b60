"""Touch-off in the sim: the mat's top surface, and a guarded move that stops where the true tool tip
meets it, reporting the arm's nominal pose."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.transforms import apply
from drivers.ports import ContactSensingArm, Tool
from mocks.mat_surface import MatSurface
from mocks.rig import SimRig
from mocks.sim_arm import TIP_RADIUS_MM, SimArm
from mocks.sim_clock import SimClock
from mocks.sim_errors import SimErrors
from motion.move_cost import MoveProfile, move_time_s
from motion.poses import tool_down_pose


def _crossing(rig: SimRig) -> tuple[np.ndarray, float, np.ndarray]:
    """A tie point (base), the upper bar's radius, and its axis direction in base."""
    mat = rig.build_mat()
    c = mat.tieable()[5]
    bar = mat.bars[c.upper_bar]
    return apply(mat.T_base_mat, c.tie_point_mm), bar.diameter_mm / 2, mat.T_base_mat[:3, :3] @ bar.direction


def test_the_surface_is_the_bar_top_the_box_top_or_the_formwork() -> None:
    rig = SimRig()
    mat = rig.build_mat()
    surface = MatSurface(mat)
    tie, r, along = _crossing(rig)
    assert surface.top_z_mm(tie[:2]) == pytest.approx(tie[2], abs=1e-6)
    across = np.cross([0.0, 0.0, 1.0], along)[:2]
    side = tie[:2] + 3.0 * across
    assert surface.top_z_mm(side) == pytest.approx(tie[2] - r + np.sqrt(r**2 - 9.0), abs=1e-6)
    assert surface.top_z_mm(side, tip_radius_mm=10.0) == pytest.approx(tie[2] - (r + 10) + np.sqrt((r + 10) ** 2 - 9.0),
                                                                       abs=1e-6)
    box = mat.clutter[0]
    top = apply(mat.T_base_mat, box.centre_mm + [0.0, 0.0, box.size_mm[2]])
    assert surface.top_z_mm(top[:2]) == pytest.approx(top[2], abs=1e-6)
    formwork = apply(mat.T_base_mat, np.array([-300.0, -300.0, 0.0]))  # off the mat
    assert surface.top_z_mm(formwork[:2]) == pytest.approx(formwork[2], abs=1e-6)


def _arm(errors: SimErrors, seed: int = 0) -> tuple[SimArm, SimClock, SimRig]:
    rig = SimRig(errors=errors)
    clock = SimClock()
    arm = SimArm(rig, clock, tool_down_pose([700.0, 0.0, 300.0]), surface=MatSurface(rig.build_mat()), seed=seed)
    arm.__enter__()
    return arm, clock, rig


def test_a_probe_descent_stops_on_the_bar_top_and_is_timed() -> None:
    arm, clock, rig = _arm(SimErrors.ideal())
    assert isinstance(arm, ContactSensingArm)
    tie, _, _ = _crossing(rig)
    arm.select_tool(Tool.PROBE, rig.T_flange_probe_drawing)
    arm.move_linear(tool_down_pose(tie + [0.0, 0.0, 30.0]), 250.0, 1200.0)
    t0 = clock.now()
    contact = arm.move_until_contact(tool_down_pose(tie - [0.0, 0.0, 30.0]), 10.0, 100.0)
    assert contact.touched
    assert contact.T_base_tcp[2, 3] == pytest.approx(tie[2], abs=0.1)
    np.testing.assert_allclose(arm.tcp_pose(), contact.T_base_tcp, atol=1e-9)
    travelled = 30.0 - (contact.T_base_tcp[2, 3] - tie[2])
    assert clock.now() - t0 == pytest.approx(move_time_s(travelled, MoveProfile(10.0, 100.0)), rel=1e-3)


def test_in_a_realistic_world_the_true_tip_decides_and_the_report_is_the_nominal_model() -> None:
    arm, _, rig = _arm(SimErrors.realistic(2), seed=1)
    tie, _, _ = _crossing(rig)
    arm.select_tool(Tool.GUN, rig.T_flange_gun_drawing)  # the cell believes the drawing
    arm.move_linear(tool_down_pose(tie + [0.0, 0.0, 20.0]), 250.0, 1200.0)
    contact = arm.move_until_contact(tool_down_pose(tie - [0.0, 0.0, 20.0]), 10.0, 100.0)
    assert contact.touched
    true_tip = (arm.true_flange_pose() @ rig.T_flange_gun)[:3, 3]
    surface = MatSurface(rig.build_mat()).top_z_mm(true_tip[:2], TIP_RADIUS_MM[Tool.GUN])
    pressed = surface - true_tip[2]  # how far past first contact the force threshold let it go
    e = rig.errors
    assert 0.0 < pressed < e.contact_overshoot_mm + 10.0 * e.contact_latency_s + 0.1
    # The reported TCP carries the gun's drawing error and the kinematic error: the cell sees a height that
    # is wrong by them, which is what touch-off calibrates against.
    assert abs(contact.T_base_tcp[2, 3] - true_tip[2]) > 0.05


def test_a_descent_through_air_runs_to_its_end() -> None:
    arm, _, rig = _arm(SimErrors.ideal())
    tie, _, _ = _crossing(rig)
    arm.select_tool(Tool.PROBE, rig.T_flange_probe_drawing)
    start = tool_down_pose(tie + [0.0, 0.0, 80.0])
    end = tool_down_pose(tie + [0.0, 0.0, 40.0])
    arm.move_linear(start, 250.0, 1200.0)
    contact = arm.move_until_contact(end, 10.0, 100.0)
    assert not contact.touched
    np.testing.assert_allclose(contact.T_base_tcp, end, atol=1e-6)
