"""The simulated arm and gun: simulated time, reach limits, and where a tie really lands."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calibration.transforms import invert
from drivers.errors import DeviceNotConnectedError, ProtectiveStopError
from drivers.ports import Tool
from mocks.gun_nose import GunNose
from mocks.rig import SimRig
from mocks.sim_arm import SimArm
from mocks.sim_clock import SimClock
from mocks.sim_gun import SimGun
from mocks.sim_world import SimWorld
from motion.poses import tool_down_pose
from motion.waypoint import Waypoint


def _arm(start: list[float] | None = None) -> tuple[SimArm, SimClock]:
    clock = SimClock()
    arm = SimArm(SimRig(), clock, tool_down_pose(start or [600.0, 0.0, 300.0]))
    arm.__enter__()
    return arm, clock


def test_a_linear_move_takes_the_trapezoid_time_on_the_sim_clock() -> None:
    arm, clock = _arm()
    arm.move_linear(tool_down_pose([630.0, 0.0, 300.0]), 250.0, 1200.0)  # 30 mm < v²/a = 52 mm: triangular
    short = 2 * np.sqrt(30.0 / 1200.0)
    assert clock.now() == pytest.approx(short)
    arm.move_linear(tool_down_pose([630.0, 300.0, 300.0]), 250.0, 1200.0)  # 300 mm: reaches cruise speed
    assert clock.now() == pytest.approx(short + 300.0 / 250.0 + 250.0 / 1200.0)
    np.testing.assert_allclose(arm.flange_pose()[:3, 3], [630.0, 300.0, 300.0])


def test_a_blended_path_does_not_stop_at_its_corners() -> None:
    arm, clock = _arm()
    corner = Waypoint(tool_down_pose([700.0, 0.0, 300.0]), 250.0, 1200.0, blend_mm=20.0)
    end = Waypoint(tool_down_pose([800.0, 0.0, 300.0]), 250.0, 1200.0, blend_mm=0.0)
    arm.move_path([corner, end])
    blended = clock.now()
    stopped_arm, stopped_clock = _arm()
    stopped_arm.move_path([Waypoint(corner.T_base_tcp, 250.0, 1200.0, 0.0), end])
    assert blended < stopped_clock.now()


def test_out_of_reach_is_a_protective_stop_that_holds_until_unlocked() -> None:
    arm, clock = _arm()
    with pytest.raises(ProtectiveStopError, match="out of reach"):
        arm.move_linear(tool_down_pose([1500.0, 0.0, 300.0]), 250.0, 1200.0)
    assert arm.status().protective_stop and clock.now() == 0.0
    with pytest.raises(ProtectiveStopError, match="operator must unlock"):
        arm.move_linear(tool_down_pose([650.0, 0.0, 300.0]), 250.0, 1200.0)
    arm.unlock_protective_stop()
    arm.move_linear(tool_down_pose([650.0, 0.0, 300.0]), 250.0, 1200.0)
    assert clock.now() > 0.0


def test_the_tcp_follows_the_selected_tool() -> None:
    arm, _ = _arm()
    rig = SimRig()
    arm.select_tool(Tool.GUN, rig.T_flange_gun)
    target = tool_down_pose([650.0, 50.0, -100.0], 0.4)
    arm.move_linear(target, 250.0, 1200.0)
    np.testing.assert_allclose(arm.tcp_pose(), target, atol=1e-9)
    np.testing.assert_allclose(arm.flange_pose(), target @ invert(rig.T_flange_gun), atol=1e-9)


def test_devices_refuse_use_before_connecting(tmp_path: Path) -> None:
    clock = SimClock()
    arm = SimArm(SimRig(), clock, tool_down_pose([600.0, 0.0, 300.0]))
    with pytest.raises(DeviceNotConnectedError):
        arm.tcp_pose()
    gun = SimGun(SimWorld(SimRig(), tmp_path / "w.json"), arm.flange_pose, lambda: True, clock)
    with pytest.raises(DeviceNotConnectedError):
        gun.tie()


def test_a_tie_lands_at_the_true_gun_tip_and_is_scored_against_the_nearest_crossing(tmp_path: Path) -> None:
    rig = SimRig()
    world = SimWorld(rig, tmp_path / "w.json")
    target = world.tie_points_base[0]
    arm, clock = _arm()
    arm.select_tool(Tool.GUN, rig.T_flange_gun)
    with SimGun(world, arm.flange_pose, lambda: True, clock) as gun:
        arm.move_linear(tool_down_pose(target + [1.0, 0.0, 0.0]), 250.0, 1200.0)
        assert gun.tie().ok
        arm.move_linear(tool_down_pose(target + [GunNose().capture_mm + 1.0, 0.0, 0.0]), 250.0, 1200.0)
        gun.tie()
    first, second = world.ties
    assert first.crossing_index is not None and first.error_mm == pytest.approx(1.0)
    assert second.crossing_index is None and not second.caught  # beyond the nose's capture: no wire on it
    assert second.error_mm == pytest.approx(GunNose().capture_mm + 1.0)  # still scored: no cut-off
    score = world.score()
    assert (score.ties_done, score.ties_off_crossing, score.double_ties) == (1, 1, 0)


def test_the_sims_nose_decides_what_can_be_tied_whatever_the_cells_policy(tmp_path: Path) -> None:
    """A crossing beside clutter: the nose lands on the clutter and the wire catches nothing; the same
    crossing counts as tieable for a slimmer nose. The score counts what the nose can tie, so a policy
    bolder than the nose shows up as an off-crossing tie, a more timid one as a skip."""
    from calibration.transforms import apply

    rig = SimRig()
    mat = rig.build_mat()
    near = next(c for c in mat.crossings
                if 10.0 < min(float(b.plan_distance_mm(c.tie_point_mm[None, :2])[0]) for b in mat.clutter) < 55.0)
    point = apply(mat.T_base_mat, near.tie_point_mm)
    wide = SimWorld(rig, tmp_path / "wide.json", GunNose(radius_mm=55.0))
    slim = SimWorld(rig, tmp_path / "slim.json", GunNose(radius_mm=5.0))
    assert len(slim.tie_points_base) > len(wide.tie_points_base)
    tie = wide.record_tie(point, 1.0, arm_moving=False)
    assert tie.blocked and not tie.caught and wide.score().ties_off_crossing == 1
    tie = slim.record_tie(point, 1.0, arm_moving=False)
    assert tie.caught and tie.crossing_index == near.index and slim.score().ties_done == 1
    # A crossing the cell reported skipped is missed, not lost; one it never mentioned is lost.
    assert wide.score(skipped_positions_mm=point[None, :]).ties_lost == wide.score().ties_lost
    untied = wide.tie_points_base[0]
    assert wide.score(skipped_positions_mm=untied[None, :]).ties_lost == wide.score().ties_lost - 1
